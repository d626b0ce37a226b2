"""The TOML bench config: devices, ROI, units, limits, settle time, method and gains.

Validated before anything moves: an unknown key, a wrong type or an out-of-range value is
one line naming the key, the value and what is allowed (:class:`ConfigError`, exit status 2).
The checks that need the devices (reachable, actuator count, ROI inside the sensor) are made
by :func:`dspgd.bench.run.open_bench`, still before the first pattern is sent.

Example (the virtual bench of docs/bench.md)::

    [devices]
    mirror = "PYRO:mirror@127.0.0.1:8000"
    camera = "PYRO:camera@127.0.0.1:8000"
    wfs = "PYRO:wfs@127.0.0.1:8000"

    [mirror]
    actuators = 64          # must match the device
    gain = 0.1              # device units per radian (or a file with one per actuator)
    offset = 0.5            # the flat pattern (or a file)
    range = [0.0, 1.0]      # what the device accepts
    max_step = 0.5          # rad per iteration

    [camera]
    metric = "strehl"
    strehl_reference = 0.1967

    [wfs]
    kind = "pdi"
    channels = 8

    [control]
    method = "dspgd2-pdi"
    iterations = 200
"""

from __future__ import annotations

from pathlib import Path

from dspgd.bench.schema import REQUIRED, Key, load
from dspgd.errors import ConfigError

WFS_KINDS = ("none", "pdi", "shack-hartmann")

SCHEMA: dict[str, dict[str, Key]] = {
    "bench": {
        "name": Key("str", "bench", "a label for logs"),
        "seed": Key("int", 0, "seed of the controller's perturbations", minimum=0),
    },
    "devices": {
        "mirror": Key("str", REQUIRED, "Pyro URI of the deformable mirror"),
        "camera": Key("str", REQUIRED, "Pyro URI of the focal-plane camera"),
        "wfs": Key("str", None, "Pyro URI of the wavefront-sensor camera"),
        "truth": Key("str", None, "virtual bench only: URI of its true-Strehl side channel"),
        "connect_timeout": Key("float", 2.0, "seconds", minimum=0, strict=True),
        "frame_timeout": Key("float", 5.0, "seconds", minimum=0, strict=True),
    },
    "mirror": {
        "actuators": Key("int", REQUIRED, "number of actuators of the device", minimum=1),
        "gain": Key(
            "float|str",
            1.0,
            "device units per radian, or a file",
        ),
        "offset": Key("float|str", 0.0, "flat pattern (device units), or a file"),
        "range": Key("floats", [0.0, 1.0], "device range [lo, hi]", length=2),
        "stroke": Key("float", None, "further limit |u| <= stroke (rad)", minimum=0, strict=True),
        "max_step": Key("float", None, "largest step per iteration (rad)", minimum=0, strict=True),
        "settle_time": Key("float", 0.0, "seconds between apply and trigger", minimum=0),
    },
    "camera": {
        "roi": Key("ints", None, "[y0, x0, height, width]", minimum=0, length=4),
        "background": Key("str", None, "dark frame file"),
        "saturation": Key("float", None, "saturated level (counts)"),
        "metric": Key(
            "str",
            "strehl",
            "global metric",
            choices=(
                "strehl",
                "sharpness",
                "power_in_bucket",
                "mean_square_radius",
                "J1",
                "J2",
                "J3",
                "J4",
            ),
        ),
        "strehl_reference": Key(
            "float", 1.0, "diffraction-limited peak / flux", minimum=0, strict=True
        ),
        "sharpness_reference": Key(
            "float", 1.0, "diffraction-limited sum I^2/(sum I)^2", minimum=0, strict=True
        ),
        "pixel_scale": Key("float", 1.0, "lambda/D per pixel", minimum=0, strict=True),
        "bucket_radius": Key("float", 1.22, "J3 radius (lambda/D)", minimum=0, strict=True),
    },
    "wfs": {
        "kind": Key("str", "none", "wavefront sensor", choices=WFS_KINDS),
        "roi": Key("ints", None, "[y0, x0, height, width]", minimum=0, length=4),
        "background": Key("str", None, "dark frame file"),
        "saturation": Key("float", None, "saturated level (counts)"),
        "channels": Key("int", 8, "PDI regions / lenslets across", minimum=1),
        "threshold": Key("float", 0.0, "centre-of-gravity threshold", minimum=0, maximum=0.99),
        "min_illumination": Key(
            "float", 0.5, "valid lenslet flux fraction", minimum=0, maximum=1, strict=True
        ),
    },
    "safety": {
        "max_bad_frames": Key("int", 3, "bad frames in a row before abort", minimum=1),
        "saturation_fraction": Key(
            "float", 0.001, "saturated pixels allowed", minimum=0, maximum=1
        ),
        "check_frozen": Key("bool", True, "refuse frames identical to the previous one"),
    },
    "control": {
        "method": Key("str", "spgd", "method", choices=()),
        "iterations": Key("int", 100, "controller iterations", minimum=1),
        "gains": Key("table", {}, "gains of the method"),
    },
    "calibration": {
        "file": Key("str", "calibration.npz", "calibration file (relative to the config)"),
        "poke": Key("float", 0.3, "push-pull poke amplitude (rad)", minimum=0, strict=True),
        "threshold": Key(
            "float",
            0.5,
            "registration threshold (fraction of the strongest)",
            minimum=0,
            maximum=1,
            strict=True,
        ),
    },
}


def load_bench(path: str | Path) -> dict:
    """The validated bench config; file paths made absolute (relative to the config)."""
    from dspgd.bench.methods import BENCH_METHODS, needs_wfs

    SCHEMA["control"]["method"] = Key("str", "spgd", "method", choices=BENCH_METHODS)
    path = Path(path)
    cfg = load(path, SCHEMA)
    base = path.resolve().parent
    for section, key in (
        ("mirror", "gain"),
        ("mirror", "offset"),
        ("camera", "background"),
        ("wfs", "background"),
        ("calibration", "file"),
    ):
        if isinstance(cfg[section][key], str):
            cfg[section][key] = str(base / cfg[section][key])
    from dspgd.bench.safety import load_vector

    n = cfg["mirror"]["actuators"]
    for key in ("gain", "offset"):  # files read now: a bad file stops before any connection
        if isinstance(cfg["mirror"][key], str):
            try:
                cfg["mirror"][key] = load_vector(cfg["mirror"][key], n, f"[mirror] {key}")
            except ValueError as exc:
                raise ConfigError(f"{path}: {exc}") from None
    for section in ("camera", "wfs"):
        bg = cfg[section]["background"]
        if bg is not None and not Path(bg).is_file():
            raise ConfigError(f"{path}: [{section}] background = {bg!r}: no such file")
    lo, hi = cfg["mirror"]["range"]
    if not lo < hi:
        raise ConfigError(f"{path}: [mirror] range = {[lo, hi]}: need lo < hi")
    method = cfg["control"]["method"]
    kind = needs_wfs(method)
    if kind != "none" and cfg["wfs"]["kind"] != kind:
        raise ConfigError(
            f"{path}: [wfs] kind = {cfg['wfs']['kind']!r}: method {method} needs {kind!r}"
        )
    if cfg["wfs"]["kind"] != "none" and cfg["devices"]["wfs"] is None:
        raise ConfigError(f"{path}: [devices] wfs is missing: [wfs] kind = {cfg['wfs']['kind']!r}")
    cfg["_path"] = str(path)
    return cfg
