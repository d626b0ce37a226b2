"""Resource limits checked before any work: the size of the study and each point's
estimated peak memory.

:func:`check_points` refuses a study of more points than :func:`points_limit` (10000, or
``DSPGD_MAX_POINTS``, or ``dspgd sweep --max-points``) before a single point is validated;
:func:`check_work` refuses one whose cost, points x realizations x iterations (the number of
realization-iterations to compute), exceeds :func:`work_limit` (1e9, or ``DSPGD_MAX_WORK``).
The paper's largest built-in experiment is 1.3e5 realization-iterations.

:func:`point_memory` estimates the peak memory of one (method, configuration) point run as one
batch of ``experiment.realizations``: the per-frame arrays of every realization (the phase
screens, the residual phase of the ``K`` frames an iteration measures, the padded far-field
field and PSF, the sensors' padded fields), the mirror's fitting matrices and the history.
It counts the large arrays and leaves out the small ones; measured against the peak that
``tracemalloc`` traces in ``run_point`` (P = 128, 16 realizations, 3 iterations), the traced
peak is 0.84 of the estimate for spgd and 0.46-0.48 for dspgd2-pdi and dspgd2-sh, so the
estimate errs high by up to a factor of about two. It is meant to refuse in one line what
cannot fit (``pupil.n_pix = 100000``, a million realizations), not to plan memory finely.

:func:`check_memory` refuses a point whose estimate exceeds :func:`memory_limit`: 80 % of the
physical memory, or ``DSPGD_MEMORY_LIMIT_GB`` (GB, 1e9 bytes) when that is set.

What a point really used is measured as it runs: :func:`measured_peak` runs a function and
returns the peak resident memory (RSS) of the process doing the work while it ran. On Linux the
process's peak is reset first (``/proc/self/clear_refs``), so each point gets its own peak
(the memory the process already held included) and not the peak of the points before it in
the same process; where that is not possible the value is the process's peak since it started
(``getrusage``'s ``ru_maxrss``), an upper bound of the point's.
"""

from __future__ import annotations

import math
import os
import resource
import time
from collections.abc import Callable
from typing import Any

from dspgd import _validation
from dspgd._validation import MEMORY_ENV, MEMORY_FRACTION, shown  # noqa: F401 - re-exported
from dspgd.errors import ConfigError
from dspgd.methods import System, get_method

#: Environment variable overriding the largest number of points of a study.
POINTS_ENV = "DSPGD_MAX_POINTS"
#: Default largest number of points of a study (experiment or sweep).
MAX_POINTS = 10_000
#: Environment variable overriding the largest cost (realization-iterations) of a study.
WORK_ENV = "DSPGD_MAX_WORK"
#: Default largest cost of a study: points x realizations x iterations.
MAX_WORK = 1e9


def physical_memory() -> int:
    """Physical memory of this machine (bytes)."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def memory_limit() -> tuple[float, str]:
    """``(limit in bytes, where it comes from)``: ``DSPGD_MEMORY_LIMIT_GB`` (GB) when set,
    else 80 % of the physical memory (:func:`dspgd._validation.memory_limit`)."""
    try:
        return _validation.memory_limit()
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _env_limit(name: str, default: float) -> tuple[float, str]:
    """``(limit, where it comes from)``: the environment variable ``name`` (a positive,
    finite number) or ``default``."""
    text = os.environ.get(name)
    if not text:
        return default, "the default"
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (value > 0 and math.isfinite(value)):
        raise ConfigError(f"{name} = {text!r}: must be a positive number")
    return value, f"{name} = {text}"


def points_limit(override: int | None = None) -> tuple[float, str]:
    """``(largest number of points, where it comes from)``: ``override`` (``--max-points``),
    else ``DSPGD_MAX_POINTS``, else :data:`MAX_POINTS`."""
    if override is not None:
        return float(override), f"--max-points {override}"
    limit, source = _env_limit(POINTS_ENV, MAX_POINTS)
    if source == "the default":
        source = f"the default; --max-points or {POINTS_ENV} raises it"
    return limit, source


def work_limit() -> tuple[float, str]:
    """``(largest cost in realization-iterations, where it comes from)``:
    ``DSPGD_MAX_WORK``, else :data:`MAX_WORK`."""
    limit, source = _env_limit(WORK_ENV, MAX_WORK)
    if source == "the default":
        source = f"the default; {WORK_ENV} raises it"
    return limit, source


def check_points(key: str, value: Any, points: int, override: int | None = None) -> None:
    """Refuse (one-line :class:`~dspgd.errors.ConfigError` naming ``key`` and ``value``) a
    study of ``points`` points (an exact integer), above :func:`points_limit`; called before
    any point is validated."""
    limit, source = points_limit(override)
    if points > limit:
        raise ConfigError(
            f"{key} = {shown(value)}: {points} points, above the limit of {limit:.0f} ({source})"
        )


def check_work(points: int, realizations: int, iterations: int) -> None:
    """Refuse (one line naming ``experiment.iterations``) a study whose cost ``points x
    realizations x iterations`` exceeds :func:`work_limit`, before any work."""
    work = points * realizations * iterations
    limit, source = work_limit()
    if work > limit:
        raise ConfigError(
            f"experiment.iterations = {shown(iterations)}: {points} points x "
            f"{shown(realizations)} realizations x {shown(iterations)} iterations = "
            f"{float(work):.3g} realization-iterations, above the limit of {limit:.3g} "
            f"({source})"
        )


def realization_terms(method: str, cfg: dict, system: System) -> dict[str, float]:
    """Bytes one realization holds at the peak of a frame, by the key that sizes each term:
    ``pupil.n_pix`` (screens and frame phases), ``metric.padding`` (the padded far field),
    ``sensor.padding`` (the sensors' padded fields) and ``experiment.iterations`` (the
    history). See the module docstring."""
    spec = get_method(method)
    p = float(system.n_pix)
    k = float(spec.frames(system))
    q = float(system.metric.padding)
    screens = 4 * p * p  # the static screen (float32)
    frames = k * 3 * 4 * p * p  # aberration + mirror phase + their sum, K frames (float32)
    farfield = k * (8 + 8 + 4) * (q * p) ** 2  # padded complex64 field, its FFT, the PSF
    sensors = 0.0
    for sensor in spec.sensors(system):
        pad = system.sensor.padding if sensor == "sh" else 2
        sensors += k * (8 + 8 + 4) * (pad * p) ** 2
    history = 8 * 8 * (cfg["experiment"]["iterations"] + 1)
    return {
        "pupil.n_pix": screens + frames,
        "metric.padding": farfield,
        "sensor.padding": sensors,
        "experiment.iterations": history,
    }


def per_realization_bytes(method: str, cfg: dict, system: System) -> float:
    """Bytes one realization holds at the peak of a frame (see the module docstring)."""
    return sum(realization_terms(method, cfg, system).values())


def fixed_bytes(system: System) -> float:
    """Bytes independent of the batch: the mirror's influence and fitting matrices (float64,
    aperture pixels x actuators, a Fried mirror's included) and the diagnostic basis."""
    p = float(system.n_pix)
    n = system.n_actuators + 1
    valid = 0.7854 * p * p
    return 2 * 8 * valid * n * n + 8 * system.diagnostic_modes * p * p


def point_memory(method: str, cfg: dict, system: System) -> float:
    """Estimated peak memory (bytes) of the point ``cfg`` of ``method``."""
    r = cfg["experiment"]["realizations"]
    return fixed_bytes(system) + r * per_realization_bytes(method, cfg, system)


def check_memory(method: str, cfg: dict, system: System, where: str = "") -> None:
    """Refuse (one-line :class:`~dspgd.errors.ConfigError`) a point whose
    estimated peak memory exceeds :func:`memory_limit`. Names ``experiment.realizations``
    when one realization fits, else the key of the largest term of one realization
    (:func:`realization_terms`): ``experiment.iterations`` for a huge history, a padding
    above its default for a huge padded field, else ``pupil.n_pix``."""
    need = point_memory(method, cfg, system)
    limit, source = memory_limit()
    if need <= limit:
        return
    terms = realization_terms(method, cfg, system)
    one = fixed_bytes(system) + sum(terms.values())
    if one > limit:
        key = _largest_term(terms, system)
        value = {
            "pupil.n_pix": system.n_pix,
            "metric.padding": system.metric.padding,
            "sensor.padding": system.sensor.padding,
            "experiment.iterations": cfg["experiment"]["iterations"],
        }[key]
    else:
        key, value = "experiment.realizations", cfg["experiment"]["realizations"]
    raise ConfigError(
        f"{where}{key} = {value!r}: {method} needs about {need / 1e9:.3g} GB at peak, above "
        f"the limit of {limit / 1e9:.3g} GB ({source}; the Experiments page of the docs)"
    )


def _largest_term(terms: dict[str, float], system: System) -> str:
    """The key to name for a realization that does not fit: its largest term's, where a
    padding at or below its default value counts as the pupil's (``pupil.n_pix`` sizes it
    too)."""
    default = System()
    padding = {
        "metric.padding": (system.metric.padding, default.metric.padding),
        "sensor.padding": (system.sensor.padding, default.sensor.padding),
    }
    key = max(terms, key=terms.get)
    if key in padding and padding[key][0] <= padding[key][1]:
        return "pupil.n_pix"
    return key


def reset_peak_rss() -> bool:
    """Reset this process's peak resident memory to its current RSS.

    Returns
    -------
    bool
        True when done (Linux: ``5`` written to ``/proc/self/clear_refs``), False where it is
        not possible (other systems).
    """
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        return False
    return True


def peak_rss() -> int:
    """Peak resident memory of this process since it started or since the last
    :func:`reset_peak_rss`.

    Returns
    -------
    int
        Bytes (``getrusage(RUSAGE_SELF).ru_maxrss``, which Linux gives in KiB).
    """
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def children_peak_rss() -> int:
    """Largest peak resident memory of the finished child processes of this process (pool
    workers).

    Returns
    -------
    int
        Bytes (``getrusage(RUSAGE_CHILDREN).ru_maxrss``: the largest child, not a sum).
    """
    return int(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss) * 1024


def measured_peak(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> tuple[Any, dict]:
    """Call ``fn(*args, **kwargs)`` and measure what it used.

    Parameters
    ----------
    fn : callable
        The work (e.g. :func:`dspgd.study.compute.run_point`).
    *args, **kwargs : Any
        Its arguments.

    Returns
    -------
    result : Any
        What ``fn`` returned.
    used : dict
        ``peak_rss`` (int, bytes): the peak resident memory of this process during the call;
        ``scope`` (str): ``"point"`` when the process's peak was reset before the call (the
        peak is that of the call, the memory the process already held included),
        ``"process"`` when it could not be (the peak of the whole process so far);
        ``seconds`` (float): the wall time of the call.
    """
    scope = "point" if reset_peak_rss() else "process"
    t0 = time.perf_counter()
    result = fn(*args, **kwargs)
    seconds = time.perf_counter() - t0
    return result, {"peak_rss": peak_rss(), "scope": scope, "seconds": seconds}
