"""Square cell grids over the pupil and their registration (paper §3.2, Eq. 26-28).

The ground floor of the package: the mirror (:mod:`dspgd.optics.deformable_mirror`), the
region sensors (:mod:`dspgd.sensors.regions`) and the local-metric adapters
(:mod:`dspgd.plant.local_metrics`) all lay square grids of cells over the same ``D x D`` pupil
square, and this module says how those grids relate. Cells of an ``n x n`` grid are indexed
row-major, ``row * n + col`` (row = y).

* :func:`group_matrix`: the 0/1 matrix ``G`` of Eq. 26 that copies a coarse command ``v`` of
  ``k x k`` actuator groups onto the fine actuators, ``u = G v``;
* :func:`overlap_weights`: the area weights ``a_nk`` of Eq. 28 between any two square grids;
* :func:`registration_matrix`: a sensor grid on a mirror's actuator cells, in the centred
  (actuators at cell centres) or the Fried (actuators on cell corners) layout;
* :func:`max_actuators`: the one limit on a mirror's actuator pitch on the pupil grid.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sparse

from dspgd._validation import check_choice, check_int

_NORMALIZE = ("columns", "rows")

#: Pupil pixels an actuator pitch must span at least (the influence functions and the
#: Shack-Hartmann lenslets are not resolved below it).
MIN_PIXELS_PER_PITCH = 2


def max_actuators(n_pix: int) -> int:
    """The most actuators across a mirror of pitch ``D / N`` on a ``P``-pixel pupil grid.

    Parameters
    ----------
    n_pix : int
        Pupil grid size ``P`` (pixels).

    Returns
    -------
    int
        ``P // 2`` (:data:`MIN_PIXELS_PER_PITCH` pixels per pitch).
    """
    return int(n_pix) // MIN_PIXELS_PER_PITCH


def group_matrix(n_fine: int, k: int, sparse_output: bool = False) -> np.ndarray:
    """0/1 matrix of ``k x k`` actuator grouping (paper §3.2, Eq. 26).

    Parameters
    ----------
    n_fine : int
        Fine grid size (``n_fine x n_fine`` actuators).
    k : int
        Group size: each coarse cell is a ``k x k`` block of fine cells; ``n_fine % k == 0``.
    sparse_output : bool, default False
        Return a scipy CSR matrix instead of a dense array.

    Returns
    -------
    G : numpy.ndarray or scipy.sparse.csr_matrix, shape (n_fine**2, (n_fine // k)**2), float64
        ``G[n, m] = 1`` when fine cell ``n = i * n_fine + j`` lies in coarse cell
        ``m = (i // k) * (n_fine // k) + j // k`` (both row-major, row = y), else 0. A coarse
        command vector ``v`` drives the fine actuators as ``u = G @ v``; each row has exactly
        one 1, each column ``k**2``.
    """
    n_fine = check_int("n_fine", n_fine, minimum=1)
    k = check_int("k", k, minimum=1)
    if n_fine % k:
        raise ValueError(f"k={k}: must divide n_fine={n_fine} (n_fine % k == 0)")
    nc = n_fine // k
    i = np.arange(n_fine)
    coarse = ((i[:, None] // k) * nc + i[None, :] // k).ravel()
    g = sparse.csr_matrix(
        (np.ones(n_fine * n_fine), (np.arange(n_fine * n_fine), coarse)),
        shape=(n_fine * n_fine, nc * nc),
    )
    return g if sparse_output else g.toarray()


def _overlap_1d(n_fine: int, n_coarse: int) -> np.ndarray:
    """Overlap length of fine interval ``i`` and coarse interval ``k`` of [0, 1], in units of
    the fine interval, shape ``(n_fine, n_coarse)``; exact (integer arithmetic)."""
    # On the common grid of n_fine * n_coarse units: fine i = [i*nc, (i+1)*nc],
    # coarse k = [k*nf, (k+1)*nf].
    i = np.arange(n_fine)[:, None]
    k = np.arange(n_coarse)[None, :]
    lo = np.maximum(i * n_coarse, k * n_fine)
    hi = np.minimum((i + 1) * n_coarse, (k + 1) * n_fine)
    return np.clip(hi - lo, 0, None) / n_coarse


def overlap_weights(n_fine: int, n_coarse: int, normalize: str = "columns") -> np.ndarray:
    """Area-overlap weights ``a_nk`` between an ``n_fine`` and an ``n_coarse`` square grid
    (paper §3.2, Eq. 28).

    Both grids tile the same square (the pupil grid, side ``D``): fine cell ``n = i * n_fine + j``
    has side ``D / n_fine``, coarse cell ``k`` side ``D / n_coarse``; both row-major (row = y).
    Any sizes are allowed (the ratio need not be an integer; ``n_coarse > n_fine`` works too).

    Parameters
    ----------
    n_fine, n_coarse : int
        Cells across each grid.
    normalize : {"columns", "rows"}, default "columns"
        ``"columns"`` (default): ``a_nk = area(n & k) / area(k)``, so each column sums to 1 and
        the coarse metric ``J_k = sum_n a_nk j_n`` (``J = a.T @ j``) is the area-weighted average
        of the fine metrics ``j_n`` over coarse cell ``k``. Rows then sum to
        ``(n_coarse / n_fine)**2``.
        ``"rows"``: ``a_nk = area(n & k) / area(n)``, the fraction of fine cell ``n`` inside
        coarse cell ``k``; each row sums to 1 (the weights with which coarse metrics drive fine
        actuator ``n``). For an integer ratio ``n_fine = k n_coarse`` this is exactly
        :func:`group_matrix` and the column-normalised matrix is ``group_matrix / k**2``.

    Returns
    -------
    numpy.ndarray, shape (n_fine**2, n_coarse**2), float64
        The weights ``a_nk``.
    """
    n_fine = check_int("n_fine", n_fine, minimum=1)
    n_coarse = check_int("n_coarse", n_coarse, minimum=1)
    check_choice("normalize", normalize, _NORMALIZE)
    frac = np.kron(_overlap_1d(n_fine, n_coarse), _overlap_1d(n_fine, n_coarse))
    if normalize == "rows":
        return frac
    # area(n & k) / area(k) = frac * area(n) / area(k)
    return frac * (n_coarse / n_fine) ** 2


def _fried_overlap(n_sensor: int, n_mirror: int) -> np.ndarray:
    """1-D overlap of ``n_sensor`` sensor cells with the cells of ``n_mirror = N + 1``
    actuators on the corners ``m / N`` of an ``N``-cell grid (each cell centred on its corner,
    clipped to the pupil square), divided by the in-pupil width of the actuator cell:
    shape ``(n_sensor, n_mirror)``."""
    s = np.arange(n_sensor + 1) / n_sensor
    c = np.arange(n_mirror) / (n_mirror - 1)
    half = 0.5 / (n_mirror - 1)
    lo, hi = np.clip(c - half, 0, 1), np.clip(c + half, 0, 1)
    overlap = np.clip(np.minimum(s[1:, None], hi) - np.maximum(s[:-1, None], lo), 0, None)
    return overlap / (hi - lo)


def registration_matrix(n_sensor: int, n_mirror: int, geometry: str = "centred") -> np.ndarray:
    """Registration of an ``n_sensor x n_sensor`` sensor on an ``n_mirror x n_mirror`` mirror.

    Entry ``(l, c)`` is the fraction of the cell of actuator ``c`` covered by sensor cell ``l``
    (row-major grids over the pupil square), shape ``(n_sensor**2, n_mirror**2)`` float64;
    each column sums to 1.

    ``geometry="centred"``: actuator ``c`` sits at the centre of cell ``c`` of a regular
    ``n_mirror`` split (the paper's matched layout): the column-normalised
    :func:`overlap_weights` of Eq. 28. A matched pair gives the identity; a sensor finer than
    the mirror averages the sensor cells inside each actuator cell; a coarser sensor gives the
    0/1 groups of Eq. 26.

    ``geometry="fried"``: ``n_mirror = N + 1`` actuators on the corners of an ``N x N`` cell
    grid (Fried geometry); each actuator's cell is centred on its corner, so with an
    ``N x N`` sensor it averages the (up to) four subapertures around it.

    Parameters
    ----------
    n_sensor : int
        Sensor cells across (>= 1).
    n_mirror : int
        Actuators across (>= 1; >= 2 for ``"fried"``).
    geometry : {"centred", "fried"}, default "centred"
        The layout (see above).

    Returns
    -------
    numpy.ndarray, shape (n_sensor**2, n_mirror**2), float64
        The registration; each column sums to 1.
    """
    n_sensor = check_int("n_sensor", n_sensor, minimum=1)
    n_mirror = check_int("n_mirror", n_mirror, minimum=1)
    check_choice("geometry", geometry, ("centred", "fried"))
    if geometry == "centred":
        return overlap_weights(n_sensor, n_mirror, "columns")
    if n_mirror < 2:
        raise ValueError(f"n_mirror={n_mirror}: the Fried geometry needs >= 2 actuators across")
    o = _fried_overlap(n_sensor, n_mirror)
    return np.kron(o, o)


def normalize_columns(matrix: np.ndarray) -> np.ndarray:
    """``matrix`` with each column divided by its sum (all-zero columns stay zero).

    Parameters
    ----------
    matrix : numpy.ndarray, shape (m, n)
        Non-negative weights.

    Returns
    -------
    numpy.ndarray, shape (m, n)
        The column-normalised weights (dtype of ``matrix``).
    """
    total = matrix.sum(axis=0, keepdims=True)
    return np.divide(matrix, total, out=np.zeros_like(matrix), where=total > 0)
