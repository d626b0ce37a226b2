"""The bandwidth study, ``dspgd paper bandwidth``: the loop rate (sensor frames per second)
each method needs to hold 80 % and 50 % of the instantaneous fitting limit in steady state,
against wind speed, on frozen flow and AR(1) turbulence, with latency, the readouts of each
method per iteration and a software overhead per frame; the rejection transfer functions on
frozen flow; a verdict on the paper's §5.2 estimate "1k/40 Hz for DSPGD ... compared to the
WFC" (docs/bandwidth.md).

==================  ===========================================================================
module              what
==================  ===========================================================================
``simulate``        one point on a chunk of screens: the bench, the turbulence, the loop
``plan``            the study config checked (``[bandwidth]``, ``[quick]``), its points, tasks
``store``           one ``.npz`` file per task (resumable) and the study on the engine
``rejection``       temporal PSDs, rejection, 0 dB crossing, integrator theory, Conan slopes
``analysis``        ratios, ``delta*``, rates needed, intervals, Fig. 13, verdict, cost
``run``             running the study: the engine, the analysis, the JSON, report, figure
``report``          the text of ``BANDWIDTH.md``
``plot``            the figure ``bandwidth.png``
==================  ===========================================================================

Outputs in ``OUT``: ``points/`` (one file per task), ``bandwidth.json`` (every number of the
report), ``BANDWIDTH.md`` and ``bandwidth.png``.
"""

from __future__ import annotations

from dspgd.paper.bandwidth.analysis import (
    CEILING_FRACTION,
    PAPER_BAND,
    PAPER_RATIO,
    SETTLE_TOLERANCE,
    analyse,
    bandwidths,
    crossing,
    half_ceiling,
    rate_needed,
    verdict,
    verdict_text,
)
from dspgd.paper.bandwidth.plan import DELTA_UNIT, Plan, Point, delta_grid, load_plan, study_path
from dspgd.paper.bandwidth.plot import plot
from dspgd.paper.bandwidth.rejection import (
    conan_cutoff,
    crossing_0db,
    integrator_crossing,
    integrator_rejection,
    log_slope,
    psd,
    rejection,
)
from dspgd.paper.bandwidth.report import report_text, write_report
from dspgd.paper.bandwidth.run import log_lines, run_study
from dspgd.paper.bandwidth.simulate import (
    REFERENCE_RATE,
    TURBULENCE,
    FrozenLayers,
    Setup,
    aberration,
    run_point,
)
from dspgd.paper.bandwidth.store import BandwidthStudy, read_point, run_task

#: The name of the report the study writes in its output folder.
REPORT = "BANDWIDTH.md"

__all__ = [
    "CEILING_FRACTION",
    "DELTA_UNIT",
    "PAPER_BAND",
    "PAPER_RATIO",
    "REFERENCE_RATE",
    "REPORT",
    "SETTLE_TOLERANCE",
    "TURBULENCE",
    "BandwidthStudy",
    "FrozenLayers",
    "Plan",
    "Point",
    "Setup",
    "aberration",
    "analyse",
    "bandwidths",
    "conan_cutoff",
    "crossing",
    "crossing_0db",
    "delta_grid",
    "half_ceiling",
    "integrator_crossing",
    "integrator_rejection",
    "load_plan",
    "log_lines",
    "log_slope",
    "plot",
    "psd",
    "rate_needed",
    "read_point",
    "rejection",
    "report_text",
    "run_point",
    "run_study",
    "run_task",
    "study_path",
    "verdict",
    "verdict_text",
    "write_report",
]
