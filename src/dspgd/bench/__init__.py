"""Closing the loop on a lab bench: devices, camera metrics, safety, calibration, run logs.

A :class:`~dspgd.bench.plant.BenchPlant` is a :class:`dspgd.plant.Plant` over device roles
(one deformable mirror, one focal-plane camera, optionally one wavefront-sensor camera), so the
same controllers that run in simulation run on the bench. Modules, one job each:

=====================  ===================================================================
``errors``             the bench's exceptions (a lost device names itself)
``devices``            adapters: python-microscope devices (local or by Pyro URI), callables
``images``             camera frames -> metrics: background, ROI, saturation, J1-J4,
                       Shack-Hartmann grid / centroids / S_r / J2, PDI region intensities
``safety``             radians <-> device units, flat offset, range, watchdog
``plant``              :class:`BenchPlant`: apply, settle, trigger, grab, timestamp
``calibration``        push-pull pokes: registration ``local_to_command``, interaction matrix
``runlog``             NetCDF run log flushed per iteration, final commands as FITS, resume
``schema``             a small TOML schema (one-line errors)
``config``             the bench config and its validation
``methods``            the one place where bench controllers are built
``run``                the closed loop with abort-to-flat
``virtual``            python-microscope devices whose images come from dspgd's optics
``cli``                ``dspgd bench calibrate | run | flat | serve-virtual``
=====================  ===================================================================

Needs the ``bench`` extra (python-microscope) for the device adapters and the virtual bench.
"""
