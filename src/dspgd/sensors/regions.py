"""Pixel -> region averaging on the pupil grid, and the actuator/sensor registration matrices.

A sensor that reports one local metric per zone of the pupil (a PDI read out per actuator block,
a Shack-Hartmann per subaperture) reduces a ``(B, P, P)`` image to ``(B, n_regions)`` values.
:class:`Regions` holds that reduction as one sparse matrix, built once, and applies it to a whole
batch with a single sparse matrix product.

Layout (docs/design.md): an ``n x n`` grid of square blocks of ``P / n`` pixels, block
``(row, col)`` (row = y) has region index ``row * n + col`` -- the index of the actuator at the
block centre of an ``n x n`` mirror with pitch ``D / n`` and of subaperture ``(row, col)`` of an
``n x n`` Shack-Hartmann.

The registration matrices between square grids (``group_matrix``, Eq. 26, and
``overlap_weights``, Eq. 28) live on the ground floor, in :mod:`dspgd.geometry`, since the
mirror needs them too; they are re-exported here.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sparse

from dspgd._validation import check_choice, check_int, check_shape
from dspgd.geometry import group_matrix, overlap_weights
from dspgd.optics.pupil import Pupil

__all__ = ["Regions", "block_regions", "group_matrix", "overlap_weights"]

_REDUCE = ("mean", "sum")


class Regions:
    """A batched pixel -> region reduction on the ``P x P`` pupil grid.

    Build the usual layouts with :func:`block_regions`.

    Parameters
    ----------
    matrix : scipy.sparse matrix or array, shape (n_regions, P*P)
        Sparse weights: ``out[r] = sum_p matrix[r, p] * image[p]`` with pixels flattened
        row-major (``p = y * P + x``). Stored as float32 CSR.
    n_pix : int
        Grid size ``P`` (pixels, >= 1).
    count : numpy.ndarray, shape (n_regions,), optional
        Pixels contributing to each region (default: the number of stored nonzeros of each
        row).
    fraction : numpy.ndarray, shape (n_regions,), optional
        Illuminated fraction of each region in [0, 1] (default: 1 where ``count > 0``, else 0).
    grid : tuple of (int, int), optional
        ``(rows, cols)`` of the region layout when it is a regular grid (None otherwise).
    reduce : {"mean", "sum"}, default "mean"
        What the weights compute (informational; set by the builder).
    """

    def __init__(
        self,
        matrix: sparse.spmatrix | sparse.sparray,
        n_pix: int,
        count: np.ndarray | None = None,
        fraction: np.ndarray | None = None,
        grid: tuple[int, int] | None = None,
        reduce: str = "mean",
    ) -> None:
        self.n_pix = check_int("n_pix", n_pix, minimum=1)
        if not sparse.issparse(matrix):
            raise TypeError(f"matrix={type(matrix).__name__}: expected a scipy.sparse matrix")
        if matrix.ndim != 2 or matrix.shape[1] != self.n_pix**2:
            raise ValueError(
                f"matrix has shape {matrix.shape}: expected (n_regions, {self.n_pix**2}) "
                f"for n_pix={self.n_pix}"
            )
        self.reduce = check_choice("reduce", reduce, _REDUCE)
        m = sparse.csr_matrix(matrix, dtype=np.float32)
        m.sum_duplicates()
        m.sort_indices()
        #: The weights, float32 CSR, shape (n_regions, P*P).
        self.matrix: sparse.csr_matrix = m
        self._matrix64: sparse.csr_matrix | None = None
        n_regions = m.shape[0]
        if count is None:
            count = np.diff(m.indptr)
        #: Pixels per region, int64, shape (n_regions,).
        self.count = np.asarray(count, dtype=np.int64).reshape(n_regions)
        if fraction is None:
            fraction = (self.count > 0).astype(np.float64)
        #: Illuminated fraction of each region in [0, 1], float64, shape (n_regions,).
        self.fraction = np.asarray(fraction, dtype=np.float64).reshape(n_regions)
        self.grid = None if grid is None else (int(grid[0]), int(grid[1]))

    @property
    def n_regions(self) -> int:
        """int: number of regions (rows of :attr:`matrix`)."""
        return self.matrix.shape[0]

    @property
    def valid(self) -> np.ndarray:
        """numpy.ndarray, shape (n_regions,), bool: regions with at least one contributing
        pixel.

        An empty region (a corner block entirely outside the aperture) always returns 0."""
        return self.count > 0

    def apply(self, values: np.ndarray) -> np.ndarray:
        """Reduce ``values`` of shape ``(..., P, P)`` to ``(..., n_regions)``.

        One sparse product ``matrix @ V`` on the values reshaped to ``(P*P, B)`` (C-ordered,
        ``B`` = product of the leading axes). That orientation is the fast one: scipy's CSR
        kernel streams each pixel's ``B`` values contiguously; the transposed copy it needs
        costs ~1 ms for ``B = 50`` at ``P = 128``, the product itself ~0.1 ms.
        float32 input gives float32, float64 gives float64, anything else float64.

        Parameters
        ----------
        values : numpy.ndarray, shape (..., P, P)
            Pixel values (e.g. ``(B, P, P)`` images); any leading axes.

        Returns
        -------
        numpy.ndarray, shape (..., n_regions), float32 or float64
            One value per region.
        """
        values = np.asarray(values)
        check_shape("values", values, (self.n_pix, self.n_pix))
        lead = values.shape[:-2]
        if values.dtype == np.float32 or values.dtype == np.float64:
            dtype = values.dtype
        else:
            dtype = np.dtype(np.float64)
        flat = values.reshape(-1, self.n_pix * self.n_pix)
        cols = np.ascontiguousarray(flat.T, dtype=dtype)  # (P*P, B)
        if dtype == np.float64:
            if self._matrix64 is None:
                self._matrix64 = self.matrix.astype(np.float64)
            out = self._matrix64 @ cols
        else:
            out = self.matrix @ cols
        return np.ascontiguousarray(out.T).reshape(*lead, self.n_regions)

    __call__ = apply

    def __repr__(self) -> str:
        grid = "" if self.grid is None else f", grid={self.grid}"
        return (
            f"Regions(n_regions={self.n_regions}, n_pix={self.n_pix}{grid}, reduce={self.reduce!r})"
        )


def block_regions(pupil: Pupil, n: int, reduce: str = "mean") -> Regions:
    """The pupil grid split into ``n x n`` square blocks of ``P / n`` pixels.

    Parameters
    ----------
    pupil : Pupil
        The sampling grid (``P = pupil.n_pix``); only pixels inside ``pupil.mask`` count.
    n : int
        Blocks across the grid (>= 1); ``P % n == 0`` is required.
    reduce : {"mean", "sum"}, default "mean"
        ``"mean"`` (weights ``1 / count``: the average over the block's in-aperture pixels)
        or ``"sum"`` (weights 1).

    Returns
    -------
    Regions
        ``n_regions = n * n``, region ``row * n + col`` (row = y) is block
        ``[row*b:(row+1)*b, col*b:(col+1)*b]`` with ``b = P / n``; ``count`` is the number of
        in-aperture pixels of each block, ``fraction = count / b**2`` its illuminated fraction.
        A block with no aperture pixel has an empty row and reads 0.
    """
    n = check_int("n", n, minimum=1)
    p = pupil.n_pix
    if p % n:
        raise ValueError(f"n={n}: must divide the pupil grid size P={p} (P % n == 0)")
    check_choice("reduce", reduce, _REDUCE)
    b = p // n
    idx = np.arange(p)
    region_of = ((idx[:, None] // b) * n + idx[None, :] // b).ravel()  # (P*P,)
    pix = np.flatnonzero(pupil.mask.ravel())
    rows = region_of[pix]
    count = np.bincount(rows, minlength=n * n)
    if reduce == "mean":
        weights = 1.0 / count[rows]
    else:
        weights = np.ones(len(pix))
    matrix = sparse.csr_matrix((weights, (rows, pix)), shape=(n * n, p * p), dtype=np.float32)
    return Regions(
        matrix, p, count=count, fraction=count / float(b * b), grid=(n, n), reduce=reduce
    )
