"""Sweep -> paper tables: a Hydra callback that reads every job's ``metrics.json``.

At the end of a multirun (any launcher: the jobs only have to write ``metrics.json`` into their
run directories under the sweep directory), ``SweepTableWriter`` collects the jobs and writes
the requested tables into the sweep directory. ``fig5``: ``fig5.csv`` (head, outlier ratio,
sigma, ADD mean, ADD recall@0.1d, REP@5px, n) and ``fig5.png`` (ADD error against sigma, one
line per head, one panel per outlier ratio: the paper's Fig. 5) plus ``fig5.md``; ``table1`` and
``table4``: the paper's Tables 1 and 4 (``paper_tables.py``); ``sweep``: one row per job;
``curves``: every job's learning curves, ``curves.csv`` / ``curves.png`` (``learning_curves.py``).

Regenerate from an existing sweep: ``python -m callbacks.sweep_tables SWEEP_DIR [--table fig5]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from .learning_curves import write_curves
from .paper_tables import table1_rows, table4_rows, write_table1, write_table4

log = logging.getLogger(__name__)

__all__ = ["SweepTableWriter", "collect_runs", "fig5_rows", "sweep_rows", "write_fig5", "write_sweep", "TABLES"]

FIG5_COLUMNS = ["head", "outlier_ratio", "sigma", "add_mean", "add_recall_0.1d", "rep_recall_5px", "n"]
# the paper's order of the heads (then anything else, sorted)
HEAD_ORDER = ["oracle", "ransac_epnp", "ransac_epnp_opencv", "cluster", "pointnet", "patch", "bpnp", "dgpnp", "dgpnp_paper"]
HEAD_LABELS = {
    "oracle": "Oracle (PnP on true inliers)",
    "ransac_epnp": "RANSAC-EPnP",
    "ransac_epnp_opencv": "RANSAC-EPnP (OpenCV defaults)",
    "pointnet": "PointNet-like PnP",
    "patch": "Patch-PnP",
    "bpnp": "BPnP",
    "dgpnp": "DG-PnP (ours)",
    "dgpnp_paper": "DG-PnP, the paper's inputs/outputs",
    "cluster": "Mean-shift centres + weak-persp. + LM (no learning)",
}


def collect_runs(sweep_dir: str | Path) -> list[dict[str, Any]]:
    """Every ``metrics.json`` below ``sweep_dir`` (sorted by path), each with its ``run_dir``.

    Raises:
        FileNotFoundError: ``sweep_dir`` is missing or holds no ``metrics.json``.
        ValueError: a ``metrics.json`` is not valid JSON (names the file).
    """
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"sweep directory {root} does not exist")
    runs = []
    for path in sorted(root.rglob("metrics.json")):
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from e
        data["run_dir"] = str(path.parent)
        runs.append(data)
    if not runs:
        raise FileNotFoundError(f"no metrics.json under {root}: did the jobs of this sweep finish?")
    return runs


def _head_key(head: str) -> tuple[int, str]:
    base = head.split("[")[0]
    return (HEAD_ORDER.index(base) if base in HEAD_ORDER else len(HEAD_ORDER), head)


def fig5_rows(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (head, outlier ratio, sigma) from the jobs' per-condition test metrics.

    The head is the job's ``pnp`` config choice, with its ``pnp.*`` command-line overrides in
    brackets (``dgpnp[use_depth=false]``); two jobs that still share a name (e.g. a seed sweep)
    are kept apart by their run directory's name. ``add_mean`` is metres.
    """
    rows = []
    seen: dict[str, int] = {}
    for run in runs:
        head = run.get("choices", {}).get("pnp")
        if head is None:
            raise ValueError(f"{run['run_dir']}/metrics.json has no choices.pnp: was it written by train.py/eval.py?")
        variant = [o[len("pnp."):] for o in run.get("overrides", []) if o.startswith("pnp.")]
        if variant:
            head = f"{head}[{','.join(variant)}]"
        seen[head] = seen.get(head, 0) + 1
        name = head if seen[head] == 1 else f"{head}#{Path(run['run_dir']).name}"
        for c in run.get("per_condition", []):
            if "sigma" not in c or "outlier_ratio" not in c:
                raise ValueError(f"{run['run_dir']}/metrics.json: per_condition rows need sigma and outlier_ratio (data=sphere)")
            rows.append({"head": name, **{k: c[k] for k in FIG5_COLUMNS[1:] if k in c}})
    rows.sort(key=lambda r: (r["outlier_ratio"], _head_key(r["head"].split("#")[0]), r["head"], r["sigma"]))
    return rows


def _markdown(rows: Sequence[dict[str, Any]]) -> str:
    """ADD mean (mm) with heads as rows and sigma as columns, one block per outlier ratio."""
    out = []
    for ratio in sorted({r["outlier_ratio"] for r in rows}):
        sub = [r for r in rows if r["outlier_ratio"] == ratio]
        sigmas = sorted({r["sigma"] for r in sub})
        heads = sorted({r["head"] for r in sub}, key=lambda h: _head_key(h.split("#")[0]) + (h,))
        out.append(f"**{ratio:.0%} outliers**: mean ADD error (mm) against the noise sigma (px)\n")
        out.append("| head | " + " | ".join(f"σ={s:g}" for s in sigmas) + " |")
        out.append("|---|" + "---|" * len(sigmas))
        for h in heads:
            vals = {r["sigma"]: r["add_mean"] for r in sub if r["head"] == h}
            label = HEAD_LABELS.get(h, HEAD_LABELS.get(h.split("[")[0], h.split("[")[0]) + h[len(h.split("[")[0]):])
            out.append(f"| {label} | " + " | ".join(f"{1000 * vals[s]:.1f}" if s in vals else "–" for s in sigmas) + " |")
        out.append("")
    return "\n".join(out)


def write_fig5(rows: Sequence[dict[str, Any]], out_dir: str | Path) -> list[Path]:
    """Write ``fig5.csv``, ``fig5.md`` and ``fig5.png`` into ``out_dir``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    csv_path, md_path, png_path = out / "fig5.csv", out / "fig5.md", out / "fig5.png"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIG5_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in FIG5_COLUMNS})
    md_path.write_text(_markdown(rows))
    ratios = sorted({r["outlier_ratio"] for r in rows})
    fig, axes = plt.subplots(1, len(ratios), figsize=(5.5 * len(ratios), 4.2), squeeze=False)
    for ax, ratio in zip(axes[0], ratios):
        sub = [r for r in rows if r["outlier_ratio"] == ratio]
        for h in sorted({r["head"] for r in sub}, key=lambda h: _head_key(h.split("#")[0]) + (h,)):
            pts = sorted((r["sigma"], 1000 * r["add_mean"]) for r in sub if r["head"] == h)
            style = "k--" if h == "oracle" else "-o"
            label = HEAD_LABELS.get(h, HEAD_LABELS.get(h.split("[")[0], h.split("[")[0]) + h[len(h.split("[")[0]):])
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, label=label, markersize=4)
        ax.set_title(f"{ratio:.0%} outliers")
        ax.set_xlabel("noise σ (px)")
        ax.set_ylabel("mean ADD error (mm)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return [csv_path, md_path, png_path]


SWEEP_METRICS = ["add_recall_0.1d", "rep_recall_5px", "ar", "add_mean", "n"]


def sweep_rows(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (job, test condition) of any sweep: the overrides that differ between the
    jobs (what was swept), the condition, and the test metrics (recalls in %, ADD in metres)."""
    ov = [dict(o.lstrip("+").split("=", 1) for o in run.get("overrides", []) if "=" in o) for run in runs]
    swept = sorted({k for d in ov for k in d if len({e.get(k) for e in ov}) > 1})
    rows = []
    for run, d in zip(runs, ov):
        for c in run.get("per_condition", []) or [{}]:
            cond = {k: c[k] for k in ("split", "sigma", "outlier_ratio") if k in c}
            rows.append({"job": Path(run["run_dir"]).name, **{k: d.get(k, "") for k in swept}, **cond, **{k: c.get(k) for k in SWEEP_METRICS}})
    return rows


def write_sweep(rows: Sequence[dict[str, Any]], out_dir: str | Path, name: str = "sweep") -> list[Path]:
    """``<name>.csv`` and ``<name>.md``: the rows of ``sweep_rows``."""
    out_dir = Path(out_dir)
    cols = list(rows[0]) if rows else ["job"]
    csv_path, md_path = out_dir / f"{name}.csv", out_dir / f"{name}.md"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)

    def cell(k: str, v: Any) -> str:
        if v is None:
            return "–"
        if k == "add_mean":
            return f"{1000 * v:.1f} mm"
        if k in ("add_recall_0.1d", "rep_recall_5px", "ar"):
            return f"{v:.1f} %"
        return str(v)

    heads = {"add_recall_0.1d": "ADD(-S)@0.1d", "rep_recall_5px": "REP@5px", "ar": "AR (MSSD, MSPD)", "add_mean": "mean ADD"}
    lines = ["| " + " | ".join(heads.get(c, c) for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(cell(c, r.get(c)) for c in cols) + " |" for r in rows]
    md_path.write_text(f"# {name}\n\n" + "\n".join(lines) + "\n")
    return [csv_path, md_path]


def curve_runs(runs: Sequence[dict[str, Any]]) -> list[Path]:
    """The jobs that logged TensorBoard events (a test-only job has no validation to plot)."""
    return [Path(r["run_dir"]) for r in runs if any(Path(r["run_dir"]).rglob("events.out.tfevents.*"))]


def write_sweep_curves(run_dirs: Sequence[Path], out_dir: str | Path) -> list[Path]:
    """``curves.csv`` / ``curves.png``: every job's learning curves (``learning_curves.py``)."""
    if not run_dirs:
        raise ValueError(f"{out_dir}: no job logged TensorBoard events (logger=tensorboard) to draw curves from")
    return write_curves(run_dirs, Path(out_dir) / "curves")


TABLES = {"fig5": (fig5_rows, write_fig5), "sweep": (sweep_rows, write_sweep), "table1": (table1_rows, write_table1), "table4": (table4_rows, write_table4),
          "curves": (curve_runs, write_sweep_curves)}


def write_tables(sweep_dir: str | Path, tables: Sequence[str], name: str | None = None) -> list[Path]:
    """Collect the sweep's jobs and write each named table into ``sweep_dir`` (``sweep`` is
    named ``<name>.*``, the sweep's task name)."""
    unknown = [t for t in tables if t not in TABLES]
    if unknown:
        raise ValueError(f"unknown table(s) {unknown}; available: {sorted(TABLES)}")
    runs = collect_runs(sweep_dir)
    paths: list[Path] = []
    for t in tables:
        rows_fn, write_fn = TABLES[t]
        paths += write_fn(rows_fn(runs), sweep_dir, name or "sweep") if t == "sweep" else write_fn(rows_fn(runs), sweep_dir)
    return paths


class SweepTableWriter(Callback):
    """Hydra callback: at the end of a multirun, write ``tables`` into the sweep directory.

    Configure under ``hydra.callbacks``: ``conf/hydra/default.yaml`` attaches ``sweep`` (one
    row per job, named after the sweep's ``task_name``) to every multirun;
    ``conf/experiment/fig5_sphere.yaml`` adds ``fig5``.
    """

    def __init__(self, tables: Sequence[str] = ("fig5",), name: str | None = None) -> None:
        self.tables, self.name = list(tables), name
        unknown = [t for t in self.tables if t not in TABLES]
        if unknown:
            raise ValueError(f"SweepTableWriter: unknown table(s) {unknown}; available: {sorted(TABLES)}")

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            paths = write_tables(sweep_dir, self.tables, self.name)
        except (FileNotFoundError, ValueError) as e:
            log.error("SweepTableWriter: %s", e)
            return
        for p in paths:
            log.info("wrote %s", p)
        md = sweep_dir / f"{self.name or 'sweep' if self.tables[0] == 'sweep' else self.tables[0]}.md"
        if md.is_file():
            print(md.read_text())
        print(f"tables written to {sweep_dir}")


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Write the paper tables of a finished sweep.")
    p.add_argument("sweep_dir")
    p.add_argument("--table", action="append", dest="tables", help=f"one of {sorted(TABLES)} (repeatable; default fig5)")
    p.add_argument("--name", default=None, help="file name of the sweep table (default: sweep)")
    a = p.parse_args(argv)
    for path in write_tables(a.sweep_dir, a.tables or ["fig5"], a.name):
        print(path)


if __name__ == "__main__":
    main()
