"""Two-sided SPGD shared by the peer implementations (the same law as ``dspgd.control.SPGD``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class SPGDLoop:
    """``u <- u + gamma (J+ - J-) du`` with Bernoulli ``du = +-tau``; ``u`` is ``(B, n)``.

    ``metric(u)`` returns the Strehl ratio ``(B,)`` for commands ``(B, n)``: the only place
    an implementation differs."""

    def __init__(
        self, metric: Callable[[np.ndarray], np.ndarray], batch: int, n_commands: int,
        gamma: float, tau: float, seed: int = 0,
    ) -> None:  # fmt: skip
        self.metric = metric
        self.u = np.zeros((batch, n_commands))
        self.gamma, self.tau = gamma, tau
        self.rng = np.random.default_rng(seed)

    def step(self) -> None:
        du = self.tau * (2.0 * self.rng.integers(0, 2, self.u.shape) - 1.0)
        dj = self.metric(self.u + du) - self.metric(self.u - du)
        self.u += self.gamma * dj[:, None] * du

    def strehl(self) -> np.ndarray:
        return self.metric(self.u)
