"""The plant: what a controller corrects, simulated or on a bench.

=====================  ==================================================================
module                 what
=====================  ==================================================================
``protocol``           :class:`Plant` and :class:`Reading`: all that a controller may see
``aberrations``        time-indexed aberration sources (static, AR(1), frozen flow)
``simulation``         :class:`SimulatedPlant`: turbulence, mirror, sensors and detectors
``local_metrics``      a sensor's readings as one local metric per channel (§2.3, §3.2)
``tiptilt``            a tip/tilt stage with its own sensor, before the mirror's loop
=====================  ==================================================================

The protocol is imported here; the simulated parts are imported from their modules.
"""

from __future__ import annotations

from dspgd.plant.protocol import Plant, Reading

__all__ = ["Plant", "Reading"]
