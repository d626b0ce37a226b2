"""What a sweep store holds: its axes, how complete it is, a summary table per grid point, and
a figure of the mean Strehl curves (``dspgd show``).

Only written realizations (``done`` flags) count; a partly finished study is summarised over
what is there.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import xarray as xr

from dspgd.files import write_with
from dspgd.study.zarr_store import METHOD_DIM, done_mask, load_verified, realization_mask

#: Figure formats that ``dspgd show --plot`` writes.
PLOT_FORMATS = (".png", ".pdf", ".svg")


def _shown(axis: str) -> str:
    return "method" if axis == METHOD_DIM else axis


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _axes(ds: xr.Dataset) -> list[str]:
    return json.loads(ds.attrs["axes"])


def _values(ds: xr.Dataset, axis: str) -> list:
    return [v.item() if hasattr(v, "item") else v for v in ds[axis].values.tolist()]


def point_rows(ds: xr.Dataset, level: float = 0.8) -> list[dict]:
    """One dict per grid point (C order of the axes): the axis values, ``n`` (realizations
    written), ``start`` and ``final`` (mean true Strehl at iteration 0 and at the last one),
    ``final_std`` (its standard deviation over realizations), ``to_level`` (first iteration
    where the mean curve reaches ``level``; None if it does not), ``reached`` (realizations
    whose curve reaches ``level`` at some iteration), ``diverged`` (written realizations that
    the loop flagged as diverged: they are in the means, and counted here so that they are
    never averaged in silently).

    Parameters
    ----------
    ds : xarray.Dataset
        A sweep store, opened.
    level : float, default 0.8
        The Strehl level of ``to_level`` and ``reached``.

    Returns
    -------
    list of dict
        One row per grid point.
    """
    axes = _axes(ds)
    strehl = np.asarray(ds["strehl"].values)  # (*axes, R, I)
    mask = np.asarray(realization_mask(ds).transpose(*axes, "realization").values)
    flagged = (
        np.asarray(ds["diverged"].transpose(*axes, "realization").values, dtype=bool)
        if "diverged" in ds
        else np.zeros(mask.shape, dtype=bool)
    )
    values = {a: _values(ds, a) for a in axes}
    rows = []
    for index in np.ndindex(*strehl.shape[: len(axes)]):
        row = {a: values[a][i] for a, i in zip(axes, index, strict=True)}
        s = strehl[index][mask[index]]  # (n, I)
        row["n"] = len(s)
        row["diverged"] = int(flagged[index][mask[index]].sum())
        if len(s):
            mean = s.mean(axis=0)
            hit = np.flatnonzero(mean >= level)
            row |= {
                "start": float(mean[0]),
                "final": float(mean[-1]),
                "final_std": float(s[:, -1].std()),
                "to_level": int(hit[0]) if hit.size else None,
                "reached": int((s >= level).any(axis=1).sum()),
            }
        rows.append(row)
    return rows


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    return [line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)]


def summary(path: str | Path, level: float = 0.8) -> str:
    """The text of ``dspgd show``: study, axes, completion and the per-point table.

    Parameters
    ----------
    path : str or pathlib.Path
        The sweep's Zarr store.
    level : float, default 0.8
        The Strehl level of the ``to_level`` and ``reached`` columns.

    Returns
    -------
    str
        The report.
    """
    ds, bad = load_verified(path)
    axes = _axes(ds)
    n_real, chunk = int(ds.attrs["realizations"]), int(ds.attrs["chunk"])
    iterations = ds.sizes["iteration"] - 1
    done = done_mask(ds)
    n_points = int(np.prod(done.shape[:-1]))
    out = [
        f"study {ds.attrs['experiment']!r} in {str(path)}: {n_points} grid points x {n_real} "
        f"realizations, {iterations} iterations, seed {ds.attrs['seed']}, "
        f"dspgd {ds.attrs['dspgd_version']}",
        "axes:",
    ]
    width = max(len(_shown(a)) for a in axes)
    for a in axes:
        vals = _values(ds, a)
        out.append(
            f"  {_shown(a).ljust(width)}  {len(vals):3d}  {', '.join(_fmt(v) for v in vals)}"
        )
    n_done, n_tasks = int(done.sum()), done.size
    per_point = np.asarray(realization_mask(ds).sum("realization").values).ravel()
    out.append(
        f"complete: {n_done} / {n_tasks} tasks ({100 * n_done / n_tasks:.0f} %) of {chunk} "
        f"realizations each; realizations per point: {per_point.min()}-{per_point.max()} of "
        f"{n_real} ({int((per_point == n_real).sum())} points complete, "
        f"{int((per_point == 0).sum())} empty)"
    )
    for line in bad:
        out.append(f"not trusted (rerun `dspgd sweep` to recompute): {line}")
    rows = point_rows(ds, level)
    header = [*map(_shown, axes), "realizations", "Strehl 0", "final Strehl (mean ± std)",
              f"iterations to {level:g}", f"reached {level:g}", "diverged"]  # fmt: skip
    cells = []
    for r in rows:
        head = [_fmt(r[a]) for a in axes] + [str(r["n"])]
        if not r["n"]:
            cells.append([*head, "-", "-", "-", "-", "-"])
            continue
        to = "-" if r["to_level"] is None else str(r["to_level"])
        cells.append([*head, f"{r['start']:.3f}", f"{r['final']:.3f} ± {r['final_std']:.3f}",
                      to, f"{r['reached']}/{r['n']}", f"{r['diverged']}/{r['n']}"])  # fmt: skip
    out += ["", f"true Strehl over the written realizations (iterations to {level:g}: first "
            "iteration where the mean curve reaches it; reached: realizations that reach it)",
            "", *_table(header, cells)]  # fmt: skip
    return "\n".join(out)


def plot(path: str | Path, out: str | Path) -> Path:
    """Mean true Strehl against iteration, one curve per grid point (one panel per method).
    Points without written realizations are left out.

    Parameters
    ----------
    path : str or pathlib.Path
        The sweep's Zarr store.
    out : str or pathlib.Path
        The figure to write (its suffix names the format: :data:`PLOT_FORMATS`); written
        whole and never through a link (:func:`dspgd.files.write_with`).

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ds, _ = load_verified(path)
    axes = _axes(ds)
    mask = realization_mask(ds)
    mean = ds["strehl"].where(mask).mean("realization")  # (*axes, iteration)
    methods = _values(ds, METHOD_DIM)
    others = [a for a in axes if a != METHOD_DIM]
    fig, panels = plt.subplots(
        1, len(methods), figsize=(4.8 * len(methods) + 0.6, 4.0), squeeze=False,
        sharey=True, constrained_layout=True,
    )  # fmt: skip
    it = ds["iteration"].values
    every = int(ds.attrs.get("diagnostics_every", 1))
    for ax, m in zip(panels[0], methods, strict=True):
        sub = mean.isel({METHOD_DIM: methods.index(m)})
        count = mask.isel({METHOD_DIM: methods.index(m)}).sum("realization")
        for index in np.ndindex(*(ds.sizes[a] for a in others)):
            sel = dict(zip(others, index, strict=True))
            if int(count.isel(sel)) == 0:
                continue
            label = ", ".join(f"{_shown(a)}={_fmt(_values(ds, a)[i])}" for a, i in sel.items())
            y = sub.isel(sel).values
            keep = np.isfinite(y) if every > 1 else slice(None)  # NaN: iterations not evaluated
            ax.plot(it[keep], y[keep], lw=1.2, label=label or m)
        ax.set_title(m, fontsize=10)
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
        if others and ax.lines:
            ax.legend(fontsize=7)
    panels[0, 0].set_ylabel("mean Strehl ratio (true)")
    title = f"sweep {ds.attrs['experiment']}"
    if ds.attrs.get("title"):
        title += f": {ds.attrs['title']}"
    fig.suptitle(f"{title} (mean over the written realizations)", fontsize=10)
    out = Path(out)
    fmt = out.suffix.lstrip(".").lower() or "png"
    try:  # whole, never through a link (the temporary file has no figure suffix)
        write_with(out, lambda tmp: fig.savefig(tmp, format=fmt, dpi=110))
    finally:
        plt.close(fig)
    return out
