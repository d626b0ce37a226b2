"""Random perturbations ``du`` for the SPGD family, drawn per realization.

Two distributions (the paper's §2.1, below Eq. 1):

* ``"bernoulli"``: ``du_i = +-tau`` with probability 1/2 each (the paper's choice);
* ``"gaussian"``: ``du_i ~ N(0, tau**2)``.

Both have zero mean and ``E[du du^T] = tau**2 I``, so the two-sided SPGD estimate
``E[(J(u + du) - J(u - du)) du] = 2 tau**2 grad J + O(tau**4)`` is the same for either.
Each realization draws from its own generator of a :class:`dspgd.random.BatchRNG`, so the
draws of realization ``b`` do not depend on the batch it runs in.
"""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_choice, check_int, check_real
from dspgd.random import BatchRNG

#: Accepted values of every controller's ``perturbation`` argument.
PERTURBATION_KINDS = ("bernoulli", "gaussian")


def bernoulli_perturbation(rng: BatchRNG, size: int, tau: float) -> np.ndarray:
    """``+-tau`` with probability 1/2 each.

    Parameters
    ----------
    rng : BatchRNG
        Per-realization generators (``B`` rows).
    size : int
        Number of perturbed channels.
    tau : float
        Amplitude (command units).

    Returns
    -------
    numpy.ndarray, shape (B, size), float64
        The perturbation.
    """
    return rng.signs((size,)) * tau


def gaussian_perturbation(rng: BatchRNG, size: int, tau: float) -> np.ndarray:
    """Normal draws with standard deviation ``tau``.

    Parameters
    ----------
    rng : BatchRNG
        Per-realization generators (``B`` rows).
    size : int
        Number of perturbed channels.
    tau : float
        Standard deviation (command units).

    Returns
    -------
    numpy.ndarray, shape (B, size), float64
        The perturbation.
    """
    return rng.standard_normal((size,)) * tau


def draw_perturbation(
    rng: BatchRNG,
    size: int,
    tau: float,
    kind: str = "bernoulli",
    scale: np.ndarray | None = None,
) -> np.ndarray:
    """A perturbation of ``size`` channels for each of the ``B`` realizations of ``rng``.

    Parameters
    ----------
    rng : BatchRNG
        Per-realization generators (``B`` rows).
    size : int
        Number of perturbed channels (actuators, modes or actuator groups).
    tau : float
        Amplitude (Bernoulli) or standard deviation (Gaussian), in the channel's units, > 0.
    kind : {"bernoulli", "gaussian"}, default "bernoulli"
        One of :data:`PERTURBATION_KINDS`.
    scale : numpy.ndarray, shape (size,), optional
        Optional per-channel factor, shape ``(size,)`` (e.g. the modal weights ``rho_u`` of
        Eq. 8): channel ``i`` gets amplitude ``tau * scale[i]``.

    Returns
    -------
    numpy.ndarray, shape (B, size)
        The perturbation ``du`` of each realization (channel units).
    """
    check_int("size", size, minimum=1)
    tau = check_real("tau", tau, minimum=0.0, inclusive=False)
    check_choice("perturbation", kind, PERTURBATION_KINDS)
    if kind == "bernoulli":
        du = bernoulli_perturbation(rng, size, tau)
    else:
        du = gaussian_perturbation(rng, size, tau)
    if scale is not None:
        du = du * scale
    return du
