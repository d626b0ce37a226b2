"""Pure-numpy toy plants for the controller tests (no optics).

Every plant hides a target command vector ``u*`` per realization and measures the error
``e = u - u*``. Realization ``b`` draws its target from ``BatchRNG(seed, realizations)``, and
every operation is elementwise or row by row, so a realization gives bit-identical readings
alone or in a batch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dspgd.plant.protocol import Reading
from dspgd.random import BatchRNG

TARGET_STREAM = 1
NOISE_STREAM = 9


def _rows(x: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``x @ matrix`` over the last axis, rounded per row (batch-independent)."""
    return np.matmul(x[..., None, :], matrix)[..., 0, :]


class ToyPlant:
    """A static plant with a hidden target.

    Parameters
    ----------
    n:
        Number of commands.
    batch / realizations:
        Realization indices (an int ``B`` means ``0 .. B-1``).
    seed:
        Seed of the targets (and of the metric noise).
    target_rms:
        Standard deviation of the Gaussian target entries.
    target:
        Explicit target, shape ``(n,)`` or ``(B, n)`` (overrides the random one).
    metric:
        ``"strehl"``: ``J = exp(-||e||^2 / n)`` (maximised); ``"quadratic"``:
        ``J = -||e||^2`` (maximised); ``"error"``: ``J = ||e||^2`` (minimised).
    local:
        None (no sensor), ``"square"`` (``e^2``, minimised), ``"abs"`` (``|e|``, an
        ``S_r``-like spot displacement, minimised) or ``"pdi"`` (``exp(-e^2)``, maximised).
    aggregate:
        Optional ``(L, n)`` matrix: local channel ``l`` reads ``sum_c A[l, c] f(e_c)`` (a
        sensor coarser than the mirror sums its actuators' signals).
    sample:
        Optional ``(L, n)`` matrix: local channel ``l`` reads ``f((W e)_l)`` (a sensor finer
        than the mirror samples the wavefront between actuators).
    local_to_command:
        Registration matrix advertised to controllers.
    slopes:
        Optional ``(2S, n)`` matrix ``G``: slopes ``G e`` reshaped ``(2, S)`` (x then y).
    metric_noise:
        Standard deviation of additive Gaussian noise on ``J`` (and on the local metrics).
    """

    def __init__(
        self,
        n: int,
        batch: int | Sequence[int] = 1,
        seed: int = 0,
        target_rms: float = 1.0,
        target: np.ndarray | None = None,
        metric: str = "strehl",
        local: str | None = None,
        aggregate: np.ndarray | None = None,
        sample: np.ndarray | None = None,
        local_to_command: np.ndarray | None = None,
        slopes: np.ndarray | None = None,
        metric_noise: float = 0.0,
    ) -> None:
        realizations = range(batch) if isinstance(batch, int) else list(batch)
        self.realizations = tuple(realizations)
        self.batch = len(self.realizations)
        self.n_commands = n
        if target is None:
            rng = BatchRNG(seed, self.realizations, stream=TARGET_STREAM)
            target = rng.standard_normal((n,)) * target_rms
        self.target = np.broadcast_to(np.asarray(target, dtype=np.float64), (self.batch, n))
        self.metric_kind = metric
        self.metric_maximize = metric != "error"
        self.local_kind = local
        self.aggregate = aggregate
        self.sample = sample
        if local is None:
            self.local_size = None
        elif aggregate is not None:
            self.local_size = aggregate.shape[0]
        elif sample is not None:
            self.local_size = sample.shape[0]
        else:
            self.local_size = n
        self.local_maximize = local == "pdi"
        self.local_to_command = local_to_command
        self.g = slopes
        self.metric_noise = metric_noise
        self.noise_rng = BatchRNG(seed, self.realizations, stream=NOISE_STREAM)
        self.frames = 0
        self.calls = 0

    def reset(self) -> None:
        self.frames = 0
        self.calls = 0

    def true_metric(self, commands: np.ndarray) -> np.ndarray:
        """Noise-free ``J`` of commands ``(B, n)``: shape ``(B,)``."""
        return self._metric(np.asarray(commands)[:, None, :] - self.target[:, None, :])[:, 0]

    def _metric(self, e: np.ndarray) -> np.ndarray:
        sq = np.sum(e * e, axis=-1)
        if self.metric_kind == "strehl":
            return np.exp(-sq / self.n_commands)
        if self.metric_kind == "quadratic":
            return -sq
        return sq

    def _local(self, e: np.ndarray) -> np.ndarray:
        f = {"square": np.square, "abs": np.abs, "pdi": lambda x: np.exp(-x * x)}[self.local_kind]
        if self.sample is not None:
            return f(_rows(e, self.sample.T))
        if self.aggregate is not None:
            return _rows(f(e), self.aggregate.T)
        return f(e)

    def measure(self, commands: np.ndarray) -> Reading:
        commands = np.asarray(commands, dtype=np.float64)
        assert commands.ndim == 3 and commands.shape[0] == self.batch
        assert commands.shape[2] == self.n_commands
        k = commands.shape[1]
        self.frames += k
        self.calls += 1
        e = commands - self.target[:, None, :]
        metric = self._metric(e)
        local = None if self.local_kind is None else self._local(e)
        if self.metric_noise:
            metric = metric + self.metric_noise * self.noise_rng.standard_normal((k,))
            if local is not None:
                local = local + self.metric_noise * self.noise_rng.standard_normal(local.shape[1:])
        slopes = None
        if self.g is not None:
            slopes = _rows(e, self.g.T).reshape(self.batch, k, 2, -1)
        return Reading(metric=metric, local=local, slopes=slopes)


def group_matrix(n_fine: int, factor: int) -> np.ndarray:
    """0/1 ``(L, n)`` matrix grouping a 1-D row of ``n_fine`` actuators in blocks of ``factor``."""
    groups = np.zeros((n_fine // factor, n_fine))
    groups[np.arange(n_fine) // factor, np.arange(n_fine)] = 1.0
    return groups


def full_rank_slopes(n: int, n_sub: int, seed: int = 3) -> np.ndarray:
    """A fixed random ``(2 n_sub, n)`` slope matrix of full column rank (well conditioned)."""
    g = np.random.default_rng(seed).standard_normal((2 * n_sub, n))
    assert np.linalg.matrix_rank(g) == n
    return g
