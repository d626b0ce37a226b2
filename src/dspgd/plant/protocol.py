"""The interface between a controller and the system it corrects (simulated or a lab bench).

A controller sees only what a real bench gives it: it sends command vectors and gets back, per
sensor frame, a global metric ``J`` (a far-field detector) and, where the method has a sensor,
a vector of local metrics ``j_n`` and/or wavefront slopes. Nothing else: a controller never
imports the optics.

A plant implements :class:`Plant`:

* ``batch``: number of realizations ``B`` driven in parallel (1 for a bench).
* ``n_commands``: length of the command vector (actuators).
* ``measure(commands)``: ``commands`` has shape ``(B, K, n_commands)``; the plant applies the
  ``K`` command vectors one after the other, one sensor frame each, and returns a
  :class:`Reading` whose arrays have shape ``(B, K, ...)``. The plant keeps the clock: each
  frame advances time-varying turbulence by ``1 / frame_rate``.
* ``reset()``: back to frame 0 with the initial aberration.

Optional, for methods that need them (a bench supplies them from its calibration):

* ``local_size``: length of the local metric vector (None when there is no sensor).
* ``metric_maximize`` / ``local_maximize``: the sense of each metric.
* ``local_to_command``: ``(local_size, n_commands)`` registration matrix: entry ``(l, c)`` is
  the weight with which local metric ``l`` drives command ``c`` (identity for a matched
  sensor and mirror; a 0/1 block matrix when actuators are grouped under one subaperture).
* ``command_range``: ``(lo, hi)``, scalars or ``(n_commands,)`` arrays in command units: the
  range the commands must stay in (a bench's device range in radians, a simulated mirror's
  stroke). Controllers keep their integrator state inside it (anti-windup: an actuator held
  at its limit stops integrating; :mod:`dspgd.control.base`). None or absent: unlimited.
* ``max_step``: largest change of any command in one controller iteration (command units);
  None or absent: unlimited.
* ``calibration_source()``: a context manager inside which frames are taken on the system's
  calibration source, without the turbulence (as AO systems measure interaction matrices on
  an internal source); the clock keeps running. The WFC baseline calibrates inside it when
  the plant has it; a bench without one calibrates on whatever light it has.

Example of a plant written outside the package (a bench driver)::

    class Bench:
        batch, n_commands, local_size = 1, 64, None
        metric_maximize, local_maximize = True, True
        def reset(self): self.dm.flat()
        def measure(self, commands):
            out = []
            for u in commands[0]:                 # K frames, one after the other
                self.dm.set(u); out.append(self.photodiode.read())
            return Reading(metric=np.array([out]))
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class Reading:
    """Sensor output for ``K`` consecutive frames of ``B`` realizations.

    Attributes
    ----------
    metric : numpy.ndarray
        Global metric ``J``, shape ``(B, K)``.
    local : numpy.ndarray or None
        Local metrics ``j_n``, shape ``(B, K, local_size)``, or None.
    slopes : numpy.ndarray or None
        Wavefront-sensor slopes (rad/m), shape ``(B, K, 2, n_subapertures)``, or None.
    """

    metric: np.ndarray
    local: np.ndarray | None = None
    slopes: np.ndarray | None = None


@runtime_checkable
class Plant(Protocol):
    """What a controller may use. See the module docstring.

    Attributes
    ----------
    batch : int
        Number of realizations ``B`` driven in parallel (1 for a bench).
    n_commands : int
        Length of the command vector.
    """

    batch: int
    n_commands: int

    def reset(self) -> None:
        """Back to frame 0 with the initial aberration."""
        ...

    def measure(self, commands: np.ndarray) -> Reading:
        """Apply ``K`` command vectors per realization, one frame each.

        Parameters
        ----------
        commands : numpy.ndarray, shape (B, K, n_commands)
            Commands in rad of mirror phase.

        Returns
        -------
        Reading
            The metrics (and slopes) of the ``K`` frames.
        """
        ...
