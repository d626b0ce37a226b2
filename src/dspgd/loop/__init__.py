"""Run a controller against a plant and record the history, batched over realizations.

Per iteration and realization :func:`run_loop` records

* ``strehl``: the true Strehl of the corrected, noiseless wavefront at the image peak
  (no PSF sampling error; see ``SimulatedPlant.evaluate``),
* ``strehl_on_axis``: the exact on-axis Strehl, tilt included,
* ``strehl_peak``: the PSF-maximum Strehl (J4 on the sampled PSF), if asked,
* ``metric``: the global metric the controller saw (noisy if the plant is noisy),
* ``residual_rms``: RMS residual phase (rad, piston removed),
* ``eta``: the correlation coefficient eta_E (Eq. 15b) between the perturbation and the
  residual wavefront in Zernike space (modes from tip),
* ``eta_step``: the same between the update actually taken and the negative residual
  (positive = a step towards the flat wavefront),
* ``frames``: sensor frames consumed since the start, calibration included,
* ``fitting_limit_now``: the instantaneous fitting limit, the true Strehl of the mirror's
  least-squares fit of the incident phase at the frame the Strehl is taken at (for a static
  aberration the static fitting limit at every iteration; NaN for a plant that does not
  report it).

The honest quantities come from the plant's ``evaluate`` (only simulated plants have it); a
plant without it (a bench) gets only ``metric`` and ``frames``. Index 0 is the state before
the first iteration.

Diagnostics every k iterations
------------------------------
``run_loop(..., diagnostics_every=k)`` (the config's ``[diagnostics] every``,
:class:`DiagnosticsParameters`; default 1) evaluates the honest quantities (``strehl``,
``strehl_on_axis``, ``strehl_peak``, ``residual_rms``, ``eta``, ``eta_step``) only at the
iterations :func:`diagnosed_iterations` marks: 0, k, 2k, ... and always the last one. The
other iterations hold NaN for them (the arrays keep their ``(B, iterations + 1)`` shape, so
an iteration index means the same at every k). ``metric`` and ``frames`` are recorded at
every iteration, and what the controller sees does not depend on k: the diagnostics cost no
frame and draw no random number, so ``metric``, the commands and the divergence flags are
bit-identical to those of k = 1, and so are the diagnostics at the evaluated iterations
(``eta`` at iteration i needs the residual before it: when iteration i - 1 was not evaluated,
its residual's Zernike modes, a cheap projection, are computed just before step i).
``History.attrs["diagnostics_every"]`` records k.

Divergence and failure, per realization
---------------------------------------
Realization ``b`` is flagged (``History.diverged[b]``, first flagged iteration in
``History.divergence_iteration[b]``, -1 where healthy) at iteration ``i`` when

* its commands after the step, or the metric it saw, are not finite (NaN or inf), or
* its commands explode: after the step some actuator's command exceeds, in magnitude,
  100 times the realization's command scale, the larger of its starting residual RMS phase
  (iteration 0) and one wave (2 pi rad). A mirror that corrects a wavefront needs commands
  of the order of the wavefront itself (its peak-to-valley is a few times its RMS), so a
  command a hundred times larger corrects nothing: it is a controller running away (a gain
  far too large: ``gamma = 1e6`` reaches 1e5 rad in one step). This test needs the honest
  residual, so only a simulated plant (one with ``evaluate``) has it; it applies from the
  first iteration, at any run length, or
* its seen metric is worse than its starting value ``m_1`` (the metric of iteration 1, the
  first the loop sees) by more than ``divergence_drop * |m_1|``, in the metric's sense
  (``plant.metric_maximize``), in every one of the last iterations of the run, for at least
  ``divergence_window`` of them (default 20 % over 10 iterations; ``divergence_window=0``
  turns this test off): the run ends collapsed. A run no longer than the window is judged
  over what there is: flagged when every iteration after the first is that much worse (two
  iterations at least; a single iteration has nothing to compare ``m_1`` with).
  ``divergence_iteration`` is then the first iteration of that final stretch. A dip the
  loop recovers from (a transient of dynamic turbulence, say) is not a failure and is not
  flagged.

``divergence_iteration`` is the first iteration any of these tests flagged. A realization
whose commands or metric turned non-finite has its commands held at their last finite value
(those before the step that failed) from then on: the plant only ever receives those held
commands for it, whatever the controller computes, and its recorded diagnostics stay those
of the held commands (``eta`` and ``eta_step`` are NaN). A collapse or an explosion of
finite commands changes nothing in the run: it is only flagged. Rows of a batch never mix
(batch invariance), so a diverged realization cannot change the others. The flag is
recorded, never averaged away: whoever reduces a History must count or exclude flagged
realizations explicitly.

A plant or controller that raises midway does not lose the run: :func:`run_loop` raises
:class:`LoopInterrupted` (chained to the original exception) carrying the History of the
iterations completed before it.

Readings enter checked
----------------------
Every reading the plant returns (``metric``, ``local``, ``slopes``; the controller's
calibration in ``start`` included) is checked where it enters, at one
``np.isfinite(...).all()`` per field. The plant only ever receives finite commands from
:func:`run_loop` (a non-finite row is replaced by the held commands before ``measure``), so a
non-finite reading always answers finite commands: it is a **plant fault** (a user's plant
returning NaN, a bench camera delivering garbage), never a divergence of the controller, and
:func:`run_loop` stops with :class:`NonFiniteReading` (a :class:`LoopInterrupted`) naming
the field, the first non-finite index, the realization and the frame, and carrying the
History of the iterations completed before it. A reading "produced by a non-finite command"
cannot occur for that reason; a plant that overflows internally on huge but finite commands
(a simulated plant driven by an absurd gain through the API; configs bound the gains) is
reported the same way. During ``start`` the fault raises
:class:`~dspgd._validation.NonFiniteReadingError` (a ``ValueError``; no history yet).
The divergence flag above is unchanged: it concerns the commands the controller computes and
the metric it reports, not the plant's readings.

The diagnostics cost about one PSF and one small matrix Fourier transform
per realization and iteration (24 ms for B = 50 on 2 cores), beside the controller's own
frames.
"""

from __future__ import annotations

from dspgd.loop.faults import LoopInterrupted, NonFiniteReading
from dspgd.loop.history import DiagnosticsParameters, History, diagnosed_iterations
from dspgd.loop.run import correlation, run_loop

__all__ = [
    "DiagnosticsParameters",
    "History",
    "LoopInterrupted",
    "NonFiniteReading",
    "correlation",
    "diagnosed_iterations",
    "run_loop",
]
