"""Reproducible random streams, one per realization.

A batch of ``B`` realizations draws its random numbers from ``B`` independent streams, one per
realization index, all derived from one seed with :class:`numpy.random.SeedSequence`. Realization
``i`` therefore sees the same numbers whether it runs alone, in a batch of 50, or in a chunk of
a larger study (the property the sweep engine relies on): batched and one-by-one results are
identical.

Every consumer draws from its own sub-stream, and every sub-stream id is in one table,
:class:`Stream` (unique values, checked by the tests): a new consumer takes a new id here.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum, unique

import numpy as np


@unique
class Stream(IntEnum):
    """The random sub-stream ids of the package (the third part of a realization's seed).

    ========================  ===  ======================================================
    member                    id   who draws from it
    ========================  ===  ======================================================
    ``SCREENS``               0    static phase screens of an experiment point
    ``AR1``                   11   innovations of the modal AR(1) turbulence
    ``PLANT_NOISE``           21   the simulated plant's metric and command noise
    ``SENSOR``                22   the local sensor's detector (photon and read noise)
    ``SLOPES``                23   the slope sensor's detector (the WFC's Shack-Hartmann)
    ``LOOP``                  31   the controller's perturbations in ``run_loop`` and
                                   ``tune_gains`` (the same numbers for both)
    ``DETECTOR``              41   a detector read with an integer seed; the virtual
                                   bench's focal-plane camera
    ``WFS_CAMERA``            42   the virtual bench's wavefront-sensor camera
    ``WFC_PRIOR``             51   the Kolmogorov draws of the WFC's MAP prior (seed
                                   :data:`dspgd.methods.wfc.PRIOR_SEED`, never a run's)
    ``CONTROLLER``            101  a controller started with an integer seed
    ========================  ===  ======================================================
    """

    SCREENS = 0
    AR1 = 11
    PLANT_NOISE = 21
    SENSOR = 22
    SLOPES = 23
    LOOP = 31
    DETECTOR = 41
    WFS_CAMERA = 42
    WFC_PRIOR = 51
    CONTROLLER = 101


def realization_seed(seed: int, realization: int, *stream: int) -> np.random.SeedSequence:
    """Seed sequence of one realization (and optional sub-stream) under a master seed.

    Parameters
    ----------
    seed : int
        Master seed of the run.
    realization : int
        Realization index.
    *stream : int
        Sub-stream ids (e.g. a :class:`Stream` member).

    Returns
    -------
    numpy.random.SeedSequence
        ``SeedSequence(seed, spawn_key=(realization, *stream))``.
    """
    return np.random.SeedSequence(int(seed), spawn_key=(int(realization), *map(int, stream)))


class BatchRNG:
    """Independent generators for a batch of realizations.

    Every draw returns an array of shape ``(B, *shape)`` whose row ``b`` comes from the
    generator of realization ``realizations[b]``.

    Parameters
    ----------
    seed : int
        Master seed of the run.
    realizations : int or sequence of int
        Realization indices in the batch, or an int ``B`` (then ``0 .. B-1``).
    stream : int, default 0
        Sub-stream id, so that different consumers (screens, perturbations, noise) of the same
        realization never share numbers.
    """

    def __init__(self, seed: int, realizations: int | Sequence[int], stream: int = 0) -> None:
        if isinstance(realizations, int | np.integer):
            realizations = range(int(realizations))
        self.seed = int(seed)
        self.realizations = tuple(int(r) for r in realizations)
        self.stream = int(stream)
        self.generators = [
            np.random.default_rng(realization_seed(self.seed, r, self.stream))
            for r in self.realizations
        ]

    @property
    def batch(self) -> int:
        """int: number of realizations ``B``."""
        return len(self.generators)

    def standard_normal(self, shape: tuple[int, ...] = (), dtype=np.float64) -> np.ndarray:
        """Standard normal draws.

        Parameters
        ----------
        shape : tuple of int, default ()
            Shape of one realization's draw.
        dtype : numpy dtype, default numpy.float64
            float64 or float32.

        Returns
        -------
        numpy.ndarray, shape (B, *shape)
            Row ``b`` from realization ``realizations[b]``.
        """
        return np.stack([g.standard_normal(shape, dtype=dtype) for g in self.generators])

    def random(self, shape: tuple[int, ...] = ()) -> np.ndarray:
        """Uniform draws on [0, 1).

        Parameters
        ----------
        shape : tuple of int, default ()
            Shape of one realization's draw.

        Returns
        -------
        numpy.ndarray, shape (B, *shape), float64
            Row ``b`` from realization ``realizations[b]``.
        """
        return np.stack([g.random(shape) for g in self.generators])

    def signs(self, shape: tuple[int, ...] = ()) -> np.ndarray:
        """Bernoulli +-1 draws.

        Parameters
        ----------
        shape : tuple of int, default ()
            Shape of one realization's draw.

        Returns
        -------
        numpy.ndarray, shape (B, *shape), float64
            Row ``b`` from realization ``realizations[b]``.
        """
        return np.stack([g.integers(0, 2, size=shape) for g in self.generators]) * 2.0 - 1.0

    def poisson(self, lam: np.ndarray) -> np.ndarray:
        """Poisson draws, one generator per row.

        Parameters
        ----------
        lam : numpy.ndarray, shape (B, ...)
            Expected values (>= 0).

        Returns
        -------
        numpy.ndarray, shape of ``lam``, int64
            The draws.
        """
        return np.stack([g.poisson(lam[b]) for b, g in enumerate(self.generators)])

    def rows(self, rows: slice) -> BatchRNG:
        """A view of the generators of the batch rows ``rows`` (draws advance the shared
        generators, as with :meth:`repeat`).

        Parameters
        ----------
        rows : slice
            Rows of the batch.

        Returns
        -------
        BatchRNG
            A view with those rows (``self`` when ``rows`` covers the batch).
        """
        generators = self.generators[rows]
        if len(generators) == len(self.generators):
            return self
        view = BatchRNG.__new__(BatchRNG)
        view.seed, view.stream = self.seed, self.stream
        view.realizations = self.realizations[rows]
        view.generators = generators
        return view

    def repeat(self, k: int) -> BatchRNG:
        """A view with each realization's generator repeated ``k`` times in a row, for a call
        that handles ``B*K`` images (``K`` frames per realization, realization-major). Draws
        advance the shared generators, so results stay independent of the batch layout.

        Parameters
        ----------
        k : int
            Repetitions of each generator.

        Returns
        -------
        BatchRNG
            A view with ``B*k`` rows (``self`` when ``k == 1``).
        """
        if k == 1:
            return self
        view = BatchRNG.__new__(BatchRNG)
        view.seed, view.stream = self.seed, self.stream
        view.realizations = tuple(r for r in self.realizations for _ in range(k))
        view.generators = [g for g in self.generators for _ in range(k)]
        return view


def as_batch_rng(rng: int | BatchRNG | None, batch: int, stream: int = 0) -> BatchRNG:
    """Accept a seed or an existing :class:`BatchRNG` (checked to have ``batch`` rows).

    Parameters
    ----------
    rng : int or BatchRNG or None
        A master seed (None: 0) or generators with ``batch`` rows.
    batch : int
        Number of realizations ``B``.
    stream : int, default 0
        Sub-stream of a generator made from a seed.

    Returns
    -------
    BatchRNG
        ``rng`` itself, or ``BatchRNG(seed, batch, stream)``.
    """
    if isinstance(rng, BatchRNG):
        if rng.batch != batch:
            raise ValueError(f"rng has {rng.batch} realizations: expected {batch}")
        return rng
    return BatchRNG(0 if rng is None else int(rng), batch, stream=stream)
