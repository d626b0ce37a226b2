"""Compiled update laws of the controllers: one pass over ``(B, n)``, in place, no allocation.

Each kernel does what the controller's numpy expressions do, in the same order of operations
(so the same bits), and the anti-windup of :mod:`dspgd.control.base` in the same pass: the
step limited to ``+-max_step`` (``u = old + clip(new - old)``), the result clipped into
``[lo, hi]`` and ``held`` set where it sits at a limit. The numpy expressions in the
controllers stay the reference (``DSPGD_KERNELS=numpy``, :mod:`dspgd._jit`).

* :func:`bernoulli_into` -- the Bernoulli perturbation ``+-tau``, drawn from each
  realization's generator through the generator's own ``next_uint32`` (the numbers
  ``Generator.integers(0, 2, size=n)`` gives, bit for bit);
* :func:`pm_into` / :func:`pz_into` -- the command stacks ``[u + du, u - du]`` and
  ``[u + du, u]``;
* :func:`spgd_into` (SPGD, Eq. 1), :func:`local_into` (DSPGD2/3, Eq. 19, and DSPGD4, Eq. 22),
  :func:`momentum_into` (momentum and CoolMomentum), :func:`adam_into` (Adam, NAdam),
  :func:`integrate_into` (the WFC integrator).

Limits are passed as ``lo``, ``hi`` (``(n,)``; empty when the plant has no range) and
``max_step`` (``<= 0``: none).
"""

from __future__ import annotations

import ctypes

import numpy as np

from dspgd._jit import ENABLED, jit, jit_inline

if ENABLED:
    from llvmlite import ir
    from numba.core import types
    from numba.extending import intrinsic

    @intrinsic
    def _next_uint32(typingctx, function, state):
        """Call a bit generator's ``next_uint32(state)`` through its C function pointer."""
        sig = types.uint32(types.uintp, types.uintp)

        def codegen(context, builder, signature, args):
            pointer = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(ir.IntType(32), [pointer])
            fn = builder.inttoptr(args[0], fnty.as_pointer())
            return builder.call(fn, [builder.inttoptr(args[1], pointer)])

        return sig, codegen

else:  # pragma: no cover - only without numba

    def _next_uint32(function, state):
        raise RuntimeError("the compiled kernels are not in use")


def generator_pointers(generators) -> tuple[int, np.ndarray]:
    """The C entry points of ``numpy.random.Generator`` objects for :func:`bernoulli_into`.

    Parameters
    ----------
    generators : sequence of numpy.random.Generator
        One per realization, all with the same bit generator type.

    Returns
    -------
    function : int
        Address of the bit generator's ``next_uint32``.
    states : numpy.ndarray, shape (B,), uintp
        Address of each generator's state (valid while the generators live).
    """
    gens = list(generators)
    kinds = {type(g.bit_generator) for g in gens}
    if len(kinds) != 1:
        raise ValueError(f"generators of several bit generator types: {sorted(map(str, kinds))}")
    function = ctypes.cast(gens[0].bit_generator.ctypes.next_uint32, ctypes.c_void_p).value
    states = np.array([g.bit_generator.ctypes.state_address for g in gens], dtype=np.uintp)
    return int(function), states


@jit
def bernoulli_into(function, states, tau, out):
    """``out[b] = +-tau``: realization ``b``'s ``integers(0, 2, size=n) * 2.0 - 1.0`` times
    ``tau`` (Lemire's bounded draw of one bit is the top bit of ``next_uint32``)."""
    for b in range(out.shape[0]):
        state = states[b]
        for i in range(out.shape[1]):
            bit = _next_uint32(function, state) >> np.uint32(31)
            out[b, i] = (np.float64(bit) * 2.0 - 1.0) * tau


@jit
def pm_into(u, du, out):
    """``out[:, 0] = u + du``, ``out[:, 1] = u - du`` (``out`` ``(B, 2, n)``)."""
    for b in range(u.shape[0]):
        for i in range(u.shape[1]):
            out[b, 0, i] = u[b, i] + du[b, i]
            out[b, 1, i] = u[b, i] - du[b, i]


@jit
def pz_into(u, du, out):
    """``out[:, 0] = u + du``, ``out[:, 1] = u`` (``out`` ``(B, 2, n)``)."""
    for b in range(u.shape[0]):
        for i in range(u.shape[1]):
            out[b, 0, i] = u[b, i] + du[b, i]
            out[b, 1, i] = u[b, i]


@jit_inline
def _limited(old, new, lo, hi, max_step, held, b, i):
    """``new`` through the step limit and the range (the ``Controller._u`` setter): the
    selects of ``np.clip`` (a NaN stays NaN)."""
    v = new
    if max_step > 0.0:
        d = v - old
        d = -max_step if d < -max_step else d
        d = max_step if d > max_step else d
        v = old + d
    if lo.size > 0:
        v = lo[i] if v < lo[i] else v
        v = hi[i] if v > hi[i] else v
        held[b, i] = (v <= lo[i]) | (v >= hi[i])
    return v


@jit
def spgd_into(u, du, dj, gain, lo, hi, max_step, held):
    """SPGD: ``u <- u + (gain * dj[b]) * du`` (``gain = s * gamma``), limited."""
    for b in range(u.shape[0]):
        c = gain * dj[b]
        for i in range(u.shape[1]):
            old = u[b, i]
            u[b, i] = _limited(old, old + c * du[b, i], lo, hi, max_step, held, b, i)


@jit
def local_into(u, du, djc, gain, d_global, gain_global, mixed, lo, hi, max_step, held):
    """DSPGD2/3: ``u <- u + (gain * djc) * du``; DSPGD4 (``mixed``) adds
    ``(gain_global * dJ[b]) * du`` to the step before it is added; limited."""
    for b in range(u.shape[0]):
        cg = gain_global * d_global[b]
        for i in range(u.shape[1]):
            t = (gain * djc[b, i]) * du[b, i]
            if mixed:
                t = t + cg * du[b, i]
            old = u[b, i]
            u[b, i] = _limited(old, old + t, lo, hi, max_step, held, b, i)


@jit
def momentum_into(u, v, du, dj, beta, gain, lo, hi, max_step, held):
    """Heavy ball: ``v <- beta v + (gain * dj[b]) * du``, ``u <- u + v``, limited."""
    for b in range(u.shape[0]):
        c = gain * dj[b]
        for i in range(u.shape[1]):
            v[b, i] = beta * v[b, i] + c * du[b, i]
            old = u[b, i]
            u[b, i] = _limited(old, old + v[b, i], lo, hi, max_step, held, b, i)


@jit
def adam_into(u, m, v, du, dj, sign, b1, b2, c1, c2, cn, eps, gamma, nesterov, lo, hi, ms, held):
    """Adam (NAdam with ``nesterov``): ``g = (sign * dj[b]) * du``; the moments; the step
    ``gamma * num / (sqrt(v / c2) + eps)`` (0 where the denominator is 0), ``num = m / c1``
    or ``b1 m / c1 + cn g``; ``c1 = 1 - b1^n``, ``c2 = 1 - b2^n``, ``cn = (1 - b1) / c1``."""
    for b in range(u.shape[0]):
        c = sign * dj[b]
        for i in range(u.shape[1]):
            g = c * du[b, i]
            m[b, i] = b1 * m[b, i] + (1.0 - b1) * g
            v[b, i] = b2 * v[b, i] + (1.0 - b2) * (g * g)
            m_hat = m[b, i] / c1
            num = b1 * m_hat + cn * g if nesterov else m_hat
            den = np.sqrt(v[b, i] / c2) + eps
            step = num / den if den > 0.0 else 0.0
            old = u[b, i]
            u[b, i] = _limited(old, old + gamma * step, lo, hi, ms, held, b, i)


@jit
def integrate_into(u, correction, gain, lo, hi, max_step, held):
    """The WFC integrator: ``u <- u - gain * correction``, limited."""
    for b in range(u.shape[0]):
        for i in range(u.shape[1]):
            old = u[b, i]
            u[b, i] = _limited(old, old - gain * correction[b, i], lo, hi, max_step, held, b, i)


class Limits:
    """The limits of a controller as the kernels take them (see the module notes).

    Parameters
    ----------
    lo, hi : numpy.ndarray, shape (n,), or None
        The command range (None: none).
    max_step : float or None
        The step limit (None: none).
    """

    def __init__(self, lo: np.ndarray | None, hi: np.ndarray | None, max_step: float | None):
        empty = np.zeros(0)
        self.lo = empty if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
        self.hi = empty if hi is None else np.ascontiguousarray(hi, dtype=np.float64)
        self.max_step = 0.0 if max_step is None else float(max_step)
