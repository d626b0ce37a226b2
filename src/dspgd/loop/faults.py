"""What stops a run midway: :class:`LoopInterrupted` (carrying the History done so far),
:class:`NonFiniteReading` (a plant fault), and the guard that holds diverged rows and checks
every reading where it enters."""

from __future__ import annotations

import numpy as np

from dspgd._validation import check_reading
from dspgd.loop.history import History


class LoopInterrupted(RuntimeError):
    """A plant or controller raised during :func:`run_loop`; ``history`` holds what was done.

    Attributes
    ----------
    history : History
        The iterations ``0 .. iteration`` (arrays ``(B, iteration + 1)``).
    iteration : int
        Number of iterations completed before the failure.
    """

    def __init__(self, message: str, history: History, iteration: int) -> None:
        super().__init__(message)
        self.history = history
        self.iteration = iteration

    def __reduce__(self):  # picklable: raised in a -j or Dask worker, re-raised here
        return type(self), (str(self), self.history, self.iteration)


class NonFiniteReading(LoopInterrupted):
    """The plant returned a non-finite reading (NaN or infinity) for finite commands: a plant
    fault (a user's plant, a bench), not a divergence of the controller.

    Attributes
    ----------
    history : History
        The iterations completed before the faulty reading (arrays ``(B, iteration + 1)``).
    iteration : int
        Number of iterations completed before it.
    field : str
        The reading's field: ``"metric"``, ``"local"`` or ``"slopes"``.
    realization : int
        The realization whose reading was non-finite (``plant.realizations[row]``).
    index : tuple of int
        Index of the first non-finite entry in ``reading.<field>``: ``(row, frame, ...)``.
    """

    def __init__(
        self,
        message: str,
        history: History,
        iteration: int,
        field: str,
        realization: int,
        index: tuple[int, ...],
    ) -> None:
        super().__init__(message, history, iteration)
        self.field, self.realization, self.index = field, realization, index

    def __reduce__(self):
        args = (str(self), self.history, self.iteration, self.field, self.realization)
        return type(self), (*args, self.index)


class _HeldRows:
    """The plant as the controller sees it: rows of flagged realizations (and any non-finite
    row) are replaced by that realization's held commands before ``measure``, and every
    reading is checked where it enters (:func:`~dspgd._validation.check_reading`: one
    ``np.isfinite(...).all()`` per field); every other attribute is the plant's. Before
    ``held`` is set (the controller's ``start``) commands pass unchanged."""

    def __init__(self, plant, realizations) -> None:
        self._plant = plant
        self._realizations = realizations
        self.held: np.ndarray | None = None  # (B, n) last finite commands, set by run_loop
        self.frozen: np.ndarray | None = None  # (B,) bool

    def __getattr__(self, name):
        return getattr(self._plant, name)

    def measure(self, commands):
        c = np.asarray(commands)
        if self.held is not None:
            bad = self.frozen | ~np.all(np.isfinite(c.reshape(c.shape[0], -1)), axis=1)
            if bad.any():
                c = np.array(c, dtype=np.float64, copy=True)
                c[bad] = self.held[bad][:, None, :]
        reading = self._plant.measure(c)
        if c.ndim >= 2:
            check_reading(reading, c.shape[0], c.shape[1], self._realizations, shape=False)
        return reading
