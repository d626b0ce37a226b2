"""The study engine shared by experiments (``dspgd run``/``paper``) and sweeps (``dspgd sweep``).

A study is points times chunks of realizations (docs/design.md, "Studies"):

* :mod:`~dspgd.study.points`: :class:`Point`, :class:`Task`, the experiment resolver
  (configuration axis x methods), chunking, the resume keys;
* :mod:`~dspgd.study.quantities`: the one table of recorded quantities (dims, dtype, units,
  long names);
* :mod:`~dspgd.study.compute`: :func:`run_point`, the unit of work;
* :mod:`~dspgd.study.executors`: in this process, a process pool, or Dask;
* :mod:`~dspgd.study.engine`: :func:`run_tasks` (resume, progress, failures, Ctrl-C);
* :mod:`~dspgd.study.netcdf_store`, :mod:`~dspgd.study.zarr_store`: the two stores, both
  verified (checksums) and locked (:mod:`~dspgd.study.lock`);
* :mod:`~dspgd.study.names`, :mod:`~dspgd.study.integrity`: safe file names, digests and
  one-line write errors.

Submodules are imported on use, so ``import dspgd.study`` stays light.
"""
