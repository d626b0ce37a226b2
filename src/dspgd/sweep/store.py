"""The Zarr store of a sweep: now :mod:`dspgd.study.zarr_store` (kept importable here)."""

from dspgd.study.zarr_store import (  # noqa: F401
    METHOD_DIM,
    STORE_FORMAT,
    Writer,
    dim_of,
    done_mask,
    done_tasks,
    open_store,
    prepare,
    realization_mask,
    store_sweep,
    template,
    verify,
)
