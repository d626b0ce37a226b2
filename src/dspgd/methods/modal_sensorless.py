"""Spec of Booth's modal wavefront-sensorless method (beyond the paper).

Sensorless (the plant of ``spgd``: the N x N mirror and the global far-field metric, no
wavefront sensor). The controller, :class:`~dspgd.control.ModalSensorless`, works on the
Zernike modes of the ``[modal]`` section (``modal.modes`` of them from Noll ``modal.first``,
as sspgd and dspgd1), projected on the mirror by least squares; one iteration is one sweep of
``2 M + 1`` frames (``M = modal.modes``: the unbiased frame and ``+-bias`` on each mode, all in
one measure call), a parabola fitted to ``ln J`` per mode (scheme ``"2n+1"``, fit
``"gaussian"``, the controller's defaults) and all modes moved at once.

Gain limits: ``gain`` in (0, 2] (the controller's: 1 is one-shot correction of the quadratic
model, 2 overshoots to the mirror image); ``bias`` in (0, pi] rad RMS of the mode (Booth uses
about 1 rad for the Strehl ratio; beyond pi the biased frames are dark and the parabola
meaningless). Defaults tuned on the Fig. 11(b) setup (``scripts/tune_beyond.py``,
docs/methods.md).
"""

from __future__ import annotations

from dspgd.control import ModalSensorless
from dspgd.methods.parts import MAX_TAU, modal_matrix, sensorless_plant
from dspgd.methods.registry import GainSpec, MethodSpec

SPECS = (
    MethodSpec(
        name="modal-sensorless",
        label="Modal sensorless (Booth)",
        reference="Booth, Opt. Lett. 32, 5 (2007); Booth et al., PNAS 99, 5788 (2002)",
        summary="Booth's modal method: per mode 2 biased frames and a parabola on ln J",
        gains=(
            GainSpec(
                "gain",
                0.25,
                0.0,
                2.0,
                help="fraction of the fitted modal correction applied per sweep",
            ),
            GainSpec(
                "bias",
                1.0,
                0.0,
                MAX_TAU,
                units="rad",
                help="modal bias amplitude, RMS of the biased mode",
            ),
        ),  # fmt: skip
        plant=sensorless_plant,
        controller=lambda plant, system, g: ModalSensorless(
            modal_matrix(plant, system), g["bias"], gain=g["gain"]
        ),
        frames_per_iteration=lambda system: 2 * system.modal.modes + 1,
    ),
)
