"""dspgd: model-free adaptive optics.

The stable surface, importable from the top level (``from dspgd import Pupil, build, run_loop``):

| name | what |
|---|---|
| :class:`Pupil` | aperture grid (``n_pix`` samples across ``D`` metres) |
| :class:`ZernikeBasis` | Noll-indexed orthonormal Zernike modes on a pupil |
| :class:`ModeBasis` | any set of modes on a pupil: fit, projection, Gram matrix |
| :func:`kolmogorov_screens`, :func:`von_karman_screens` | turbulence phase screens (rad) |
| :func:`zernike_screens` | screens of Zernike statistics (rad), batched |
| :class:`ZernikeAR1`, :class:`FrozenFlow` | evolving turbulence |
| :class:`DeformableMirror` | continuous face-sheet mirror (commands -> phase) |
| :class:`FarField` | PSF, Strehl and the SPGD metrics J1-J4 |
| :class:`ShackHartmann`, :class:`PointDiffractionInterferometer` | wavefront sensors |
| :class:`Detector` | the detector model: photon and read noise |
| :class:`StaticAberration` | a fixed stack of aberrations to correct |
| :class:`System`, :func:`build` | the paper's methods by name: plant and controller |
| :func:`run_loop`, :class:`History` | close the loop and record what happened |
| :func:`tune_gains` | grid search of a controller's gains |
| :class:`Wavelength` | phase (rad) <-> OPD (m) <-> mirror surface (m), r0 scaling |
| :func:`load_config`, :func:`parse_config` | an experiment config (TOML) read and validated |
| :func:`run_experiment` | run an experiment config into a folder (resumable) |
| :func:`open_results` | read a results file (NetCDF) into an xarray Dataset |
| :func:`plot_experiment` | the figure of an experiment's results |
| :func:`load_sweep`, :func:`run_sweep` | a parameter study on Dask into a Zarr store |
| :class:`ConfigError` | bad input: one line naming the field, value and rule |

Names are imported on first use (module ``__getattr__``), so ``import dspgd`` stays cheap: it
imports neither the optics nor Dask. Everything else lives in the sub-packages, one floor
each (:mod:`dspgd.optics`, :mod:`dspgd.sensors`, :mod:`dspgd.plant`, :mod:`dspgd.control`,
:mod:`dspgd.loop`, :mod:`dspgd.methods`, :mod:`dspgd.config`, :mod:`dspgd.study`,
:mod:`dspgd.bench`, :mod:`dspgd.paper`, :mod:`dspgd.cli`) and may change between minor
versions.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from dspgd._version import __version__

#: public name -> module that defines it
_API = {
    "Pupil": "dspgd.optics.pupil",
    "ZernikeBasis": "dspgd.optics.zernike",
    "ModeBasis": "dspgd.optics.modes",
    "kolmogorov_screens": "dspgd.optics.turbulence",
    "von_karman_screens": "dspgd.optics.turbulence",
    "zernike_screens": "dspgd.optics.turbulence",
    "ZernikeAR1": "dspgd.optics.turbulence",
    "FrozenFlow": "dspgd.optics.turbulence",
    "DeformableMirror": "dspgd.optics.deformable_mirror",
    "FarField": "dspgd.optics.far_field",
    "ShackHartmann": "dspgd.sensors.shack_hartmann",
    "PointDiffractionInterferometer": "dspgd.sensors.point_diffraction",
    "Detector": "dspgd.sensors.detector",
    "StaticAberration": "dspgd.plant.aberrations",
    "System": "dspgd.methods",
    "build": "dspgd.methods",
    "run_loop": "dspgd.loop",
    "History": "dspgd.loop",
    "tune_gains": "dspgd.control.tuning",
    "Wavelength": "dspgd.units",
    "load_config": "dspgd.config.io",
    "parse_config": "dspgd.config.io",
    "run_experiment": "dspgd.study.experiment",
    "open_results": "dspgd.study.netcdf_store",
    "plot_experiment": "dspgd.paper.figures",
    "load_sweep": "dspgd.config.sweep",
    "run_sweep": "dspgd.study.sweep",
    "ConfigError": "dspgd.errors",
}

__all__ = [
    "__version__",
    "Pupil",
    "ZernikeBasis",
    "ModeBasis",
    "kolmogorov_screens",
    "von_karman_screens",
    "zernike_screens",
    "ZernikeAR1",
    "FrozenFlow",
    "DeformableMirror",
    "FarField",
    "ShackHartmann",
    "PointDiffractionInterferometer",
    "Detector",
    "StaticAberration",
    "System",
    "build",
    "run_loop",
    "History",
    "tune_gains",
    "Wavelength",
    "load_config",
    "parse_config",
    "run_experiment",
    "open_results",
    "plot_experiment",
    "load_sweep",
    "run_sweep",
    "ConfigError",
]

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from dspgd.config.io import load_config, parse_config
    from dspgd.config.sweep import load_sweep
    from dspgd.control.tuning import tune_gains
    from dspgd.errors import ConfigError
    from dspgd.loop import History, run_loop
    from dspgd.methods import System, build
    from dspgd.optics.deformable_mirror import DeformableMirror
    from dspgd.optics.far_field import FarField
    from dspgd.optics.modes import ModeBasis
    from dspgd.optics.pupil import Pupil
    from dspgd.optics.turbulence import (
        FrozenFlow,
        ZernikeAR1,
        kolmogorov_screens,
        von_karman_screens,
        zernike_screens,
    )
    from dspgd.optics.zernike import ZernikeBasis
    from dspgd.paper.figures import plot_experiment
    from dspgd.plant.aberrations import StaticAberration
    from dspgd.sensors.detector import Detector
    from dspgd.sensors.point_diffraction import PointDiffractionInterferometer
    from dspgd.sensors.shack_hartmann import ShackHartmann
    from dspgd.study.experiment import run_experiment
    from dspgd.study.netcdf_store import open_results
    from dspgd.study.sweep import run_sweep
    from dspgd.units import Wavelength


def __getattr__(name: str) -> Any:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'dspgd' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access skips __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
