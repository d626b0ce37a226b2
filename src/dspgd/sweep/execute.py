"""Executors of a sweep: now :mod:`dspgd.study.executors` (kept importable here)."""

from dspgd.study.executors import (  # noqa: F401
    IN_PROCESS,
    WORKER_ENV,
    WORKER_MALLOC,
    ClusterError,
    OnDask,
    Outcome,
    ProcessPool,
    SchedulerLost,
    Serial,
    check_workers,
    connect,
    dask_client,
    local_cluster,
    local_workers,
)
