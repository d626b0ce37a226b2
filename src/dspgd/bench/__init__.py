"""Closing the loop on a lab bench: devices, camera metrics, safety, calibration, run logs.

A :class:`~dspgd.bench.plant.BenchPlant` is a :class:`dspgd.plant.Plant` over device roles
(one deformable mirror, one focal-plane camera, optionally one wavefront-sensor camera), so the
same controllers that run in simulation run on the bench. Modules, one job each:

=====================  ===================================================================
``devices``            adapters: python-microscope devices (local or by Pyro URI), callables;
                       each device's kind checked on connect
``images``             camera frames -> metrics: background, ROI, saturation, J1-J4,
                       Shack-Hartmann grid / centroids / S_r / J2, PDI region intensities
``safety``             radians <-> device units, flat offset, range, watchdog
``plant``              :class:`BenchPlant`: apply, settle, trigger, grab, timestamp
``calibration``        push-pull pokes: registration ``local_to_command``, interaction matrix
``runlog``             NetCDF run log flushed per iteration, final commands as FITS, resume
``sections``           TOML sections as :mod:`dspgd.parameters` dataclasses (one-line errors)
``config``             the bench config, its sections and the check of its units
``methods``            the one place where bench controllers are built
``run``                open and check a bench, the closed loop with abort-to-flat
``virtual``            python-microscope devices whose images come from dspgd's optics
=====================  ===================================================================

The exceptions are :mod:`dspgd.errors`' (``ConfigError``, ``BenchError``, ``DeviceLost``,
``SafetyError``); the command line is :mod:`dspgd.cli.bench` (``dspgd bench calibrate | run |
flat | serve-virtual``).

Needs the ``bench`` extra (python-microscope) for the device adapters and the virtual bench.
"""
