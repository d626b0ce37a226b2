"""The matrix Fourier transform of the Fourier seam: a separable DFT onto chosen output
samples by two matrix products.

:class:`MatrixFourierTransform` holds its matrices (and their transposes and conjugates):
holding the instance is the cache, as prysm's ``fttools.MDFT`` and hcipy's
``MatrixFourierTransform``; each user (the far field, the sensors) owns its transforms.
"""

from __future__ import annotations

import numpy as np

import dspgd.backend as _be

xp = _be.xp

KRON_MAX_FLOP_RATIO = 6.0


def dft_matrix(
    n_in: int, n_fft: int, bins: np.ndarray | None = None, scale: float = 1.0
) -> np.ndarray:
    """Rows of the ``n_fft``-point DFT matrix applied to ``n_in`` samples (zero-padded):
    ``W[k, x] = scale * exp(-2 pi i (bins[k] x mod n_fft) / n_fft)``, ``(len(bins), n_in)``
    complex64 (``bins`` default ``0 .. n_fft - 1``). The phase is reduced modulo ``n_fft``
    in integers, so the matrix is exact to complex64 rounding.

    Parameters
    ----------
    n_in : int
        Input samples (before zero padding).
    n_fft : int
        DFT length.
    bins : numpy.ndarray of int, optional
        Frequency bins (rows) to keep (default all, ``0 .. n_fft - 1``).
    scale : float, default 1.0
        Factor on every entry.

    Returns
    -------
    numpy.ndarray, shape (len(bins), n_in), complex64
        The matrix ``W``.
    """
    k = np.arange(n_fft) if bins is None else np.asarray(bins, dtype=np.int64)
    x = np.arange(n_in)
    return (scale * np.exp(-2j * np.pi * (np.outer(k, x) % n_fft) / n_fft)).astype(np.complex64)


class MatrixFourierTransform:
    """Separable discrete Fourier transform ``F = Wy X Wx^T`` by two matrix products.

    Parameters
    ----------
    wy, wx : numpy.ndarray, shapes (Sy, Py) and (Sx, Px), complex64
        The 1-D transform matrices along y and x (e.g. from :func:`dft_matrix`); stored
        once, with the transposes and conjugates the products need.

    Notes
    -----
    The products run per *frame* (the first axis of the input; a frame holds one image
    ``(Py, Px)`` or a stack ``(n, Py, Px)``), each frame one fixed-shape BLAS call, so a
    frame's result does not depend on how many frames are transformed together (batch
    invariance). :meth:`forward` contracts x first (``X Wx^T``, all the frame's rows at once),
    then y: by ``Wy @`` for single images, by one product over the transposed stack for
    stacks of small images (one call per frame instead of one per image). :meth:`adjoint`
    runs the same steps in reverse order with the conjugate matrices.
    """

    def __init__(self, wy: np.ndarray, wx: np.ndarray) -> None:
        self.wy = xp.ascontiguousarray(wy, dtype=np.complex64)
        self.wx = xp.ascontiguousarray(wx, dtype=np.complex64)
        self._wx_t = xp.ascontiguousarray(self.wx.T)  # (Px, Sx)
        self._wy_t = xp.ascontiguousarray(self.wy.T)  # (Py, Sy)
        self._wy_h = xp.ascontiguousarray(self.wy.conj().T)  # (Py, Sy)
        self._wx_c = xp.ascontiguousarray(self.wx.conj())  # (Sx, Px)
        self._kron: np.ndarray | None = None

    @property
    def input_shape(self) -> tuple[int, int]:
        """tuple of (int, int): ``(Py, Px)``, the input image shape."""
        return self.wy.shape[1], self.wx.shape[1]

    @property
    def output_shape(self) -> tuple[int, int]:
        """tuple of (int, int): ``(Sy, Sx)``, the output shape."""
        return self.wy.shape[0], self.wx.shape[0]

    @classmethod
    def padded_fft_bins(
        cls,
        n_in: int,
        n_fft: int,
        rows: np.ndarray | None = None,
        cols: np.ndarray | None = None,
        scale: float = 1.0,
    ) -> MatrixFourierTransform:
        """The bins ``rows`` (y) x ``cols`` (x) of the ``n_fft x n_fft`` zero-padded FFT of an
        ``n_in x n_in`` image, times ``scale``: a new transform, which its caller keeps.

        Parameters
        ----------
        n_in : int
            Image side (before zero padding).
        n_fft : int
            DFT length per axis.
        rows : numpy.ndarray of int, optional
            Frequency bins along y (default all).
        cols : numpy.ndarray of int, optional
            Frequency bins along x (default all).
        scale : float, default 1.0
            Factor on the y matrix ``Wy``. When ``rows`` and ``cols`` are the same bins,
            ``Wx`` is the same matrix and carries it too (the transform is then scaled by
            ``scale**2``); every caller in the package uses 1.

        Returns
        -------
        MatrixFourierTransform
            The transform.
        """
        wy = dft_matrix(n_in, n_fft, rows, scale)
        wx = wy if _key(rows) == _key(cols) else dft_matrix(n_in, n_fft, cols)
        return cls(wy, wx)

    def forward(self, x: np.ndarray, contract_first: str = "x") -> np.ndarray:
        """``Wy X Wx^T`` of a stack of frames.

        Parameters
        ----------
        x : numpy.ndarray, shape (F, Py, Px) or (F, n, Py, Px)
            Frames of single images or of stacks of ``n`` images.
        contract_first : {"x", "y"}, default "x"
            The axis contracted first for single-image frames; the two orders round
            differently (~1e-7 relative), so a caller keeps one.

        Returns
        -------
        numpy.ndarray, shape (F, Sy, Sx) or (F, n, Sy, Sx), complex64
            The transforms.
        """
        py, px = self.input_shape
        sy, sx = self.output_shape
        x = xp.asarray(x, dtype=np.complex64)
        if x.ndim == 3:
            if contract_first == "y":
                return xp.matmul(xp.matmul(self.wy, x), self._wx_t)
            return xp.matmul(self.wy, xp.matmul(x, self._wx_t))
        f, n = x.shape[0], x.shape[1]
        if self.stacked_by_kron:  # one (n, Py Px) @ (Py Px, Sy Sx) product per frame
            return xp.matmul(x.reshape(f, n, py * px), self._kron_t()).reshape(f, n, sy, sx)
        t = xp.matmul(x.reshape(f, n * py, px), self._wx_t)  # (F, n Py, Sx): x bins
        t = t.reshape(f, n, py, sx).transpose(0, 1, 3, 2).reshape(f, n * sx, py)
        out = xp.matmul(t, self._wy_t)  # (F, n Sx, Sy)
        return xp.ascontiguousarray(out.reshape(f, n, sx, sy).transpose(0, 1, 3, 2))

    @property
    def stacked_by_kron(self) -> bool:
        """bool: stacks of images (:meth:`forward` of ``(F, n, Py, Px)``) are transformed by
        one product with the 2-D DFT matrix ``kron(Wy, Wx)`` instead of two separable ones.

        True when the Kronecker product costs at most :data:`KRON_MAX_FLOP_RATIO` times the
        multiplications of the separable pair: it does more arithmetic, but as one
        well-shaped matrix product per frame, without the two transposed copies of the
        separable route (measured for the Shack-Hartmann's spots, one frame, 2-core machine:
        4 x 4 -> 8 x 8 pixels, 812 spots, 548 -> 159 us; 3 x 3 -> 6 x 6, 3228 spots, 1082 ->
        205 us; 8 x 8 -> 16 x 16, 208 spots, flop ratio 5.3, 488 -> 392 us)."""
        py, px = self.input_shape
        sy, sx = self.output_shape
        return py * px * sy * sx <= KRON_MAX_FLOP_RATIO * (py * px * sx + sx * py * sy)

    def _kron_t(self) -> np.ndarray:
        """``kron(Wy, Wx).T`` ``(Py Px, Sy Sx)`` complex64, built once."""
        if self._kron is None:
            k = xp.kron(self.wy.astype(np.complex128), self.wx.astype(np.complex128))
            self._kron = xp.ascontiguousarray(k.T.astype(np.complex64))
        return self._kron

    def adjoint(self, f: np.ndarray) -> np.ndarray:
        """``Wy^H F conj(Wx)``: the adjoint of :meth:`forward` (the inverse up to scale for a
        complete DFT).

        Parameters
        ----------
        f : numpy.ndarray, shape (F, Sy, Sx)
            Single-image frames of spectra.

        Returns
        -------
        numpy.ndarray, shape (F, Py, Px), complex64
            The adjoint transforms.
        """
        return xp.matmul(xp.matmul(self._wy_h, f), self._wx_c)

    def cost(self) -> float:
        """Complex multiply-adds of one forward transform of one image (x first).

        Returns
        -------
        float
            The operation count.
        """
        py, px = self.input_shape
        sy, sx = self.output_shape
        return float(py * px * sx + sy * py * sx)


def _key(bins) -> tuple | None:
    return None if bins is None else tuple(int(b) for b in np.asarray(bins).ravel())
