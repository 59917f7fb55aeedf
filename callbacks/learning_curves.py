"""Learning curves of finished runs, read from their TensorBoard event files.

Every training run logs ``val/*`` once per validation (with ``val/elapsed_s``, the wall time
since the fit started) and ``train/*`` every ``trainer.log_every_n_steps`` steps. This module
turns one or more run directories into one table and one figure:

* ``<out>.csv``: one row per (run, validation): ``run, step, elapsed_s`` and every ``val/``
  scalar of that step, plus the latest ``train/loss*``, ``train/kp_*`` and ``train/xyz_*`` values logged at or before it;
* ``<out>.png``: val ADD(-S)@0.1d against wall time, val mean ADD against steps, and the
  training loss against steps, one line per run.

``python -m callbacks.learning_curves RUN_DIR [RUN_DIR ...] --out docs/curves`` (a sweep
directory stands for all its jobs). A run is labelled by its ``metrics.json`` choices (extractor
/ pnp / depth_ablation) when it has one, else by its directory name.
"""

from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Sequence
from pathlib import Path

__all__ = ["read_scalars", "curve_rows", "run_label", "write_curves", "find_runs"]

# what the three panels plot
RECALL_TAG, ERROR_TAG, TRAIN_LOSS_TAG = "val/add_recall_0.1d", "val/add_mean", "train/loss"
TRAIN_PREFIXES = ("train/loss", "train/kp_", "train/xyz_")  # the losses and the diagnostics (train/kp_vs_centre, train/xyz_vs_centre)


def read_scalars(run_dir: str | Path) -> dict[str, list[tuple[int, float]]]:
    """``tag -> [(step, value)]`` (sorted by step) from every event file under
    ``run_dir/tensorboard`` (or ``run_dir`` itself).

    Raises:
        FileNotFoundError: no TensorBoard event file under ``run_dir``.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    root = Path(run_dir)
    files = sorted(root.rglob("events.out.tfevents.*"))
    if not files:
        raise FileNotFoundError(f"{root}: no TensorBoard event file (events.out.tfevents.*) below it; was it run with logger=tensorboard?")
    out: dict[str, dict[int, float]] = {}
    for f in files:
        ea = EventAccumulator(str(f), size_guidance={"scalars": 0, "images": 1, "histograms": 1, "tensors": 1})
        ea.Reload()
        for tag in ea.Tags().get("scalars", []):
            d = out.setdefault(tag, {})
            for e in ea.Scalars(tag):
                d[int(e.step)] = float(e.value)  # a resumed run's later file wins at the same step
    return {tag: sorted(d.items()) for tag, d in out.items()}


def curve_rows(scalars: dict[str, list[tuple[int, float]]], label: str) -> list[dict[str, float | int | str]]:
    """One row per validation step (the steps at which ``val/elapsed_s`` or, without it,
    ``val/add_mean`` was logged): ``run``, ``step``, ``elapsed_s`` (None when not logged),
    every ``val/`` scalar at that step, and each ``train/loss*`` / ``train/kp_*`` / ``train/xyz_*`` scalar's last value at or
    before it."""
    anchor = "val/elapsed_s" if "val/elapsed_s" in scalars else next((t for t in (ERROR_TAG, RECALL_TAG) if t in scalars), None)
    if anchor is None:
        return []
    val_tags = sorted(t for t in scalars if t.startswith("val/") and t != "val/elapsed_s")
    train_tags = sorted(t for t in scalars if t.startswith(TRAIN_PREFIXES))
    by_tag = {t: dict(scalars[t]) for t in val_tags + ["val/elapsed_s"] if t in scalars}
    rows = []
    for step, _ in scalars[anchor]:
        row: dict[str, float | int | str | None] = {"run": label, "step": step, "elapsed_s": by_tag.get("val/elapsed_s", {}).get(step)}
        for t in val_tags:
            row[t] = by_tag[t].get(step)
        for t in train_tags:
            before = [v for s, v in scalars[t] if s <= step]
            row[t] = before[-1] if before else None
        rows.append(row)
    return rows


def run_label(run_dir: str | Path) -> str:
    """``extractor/pnp`` (+ ``/depth_ablation``) from the run's ``metrics.json``, else its name."""
    p = Path(run_dir) / "metrics.json"
    if p.is_file():
        try:
            ch = json.loads(p.read_text()).get("choices", {})
        except json.JSONDecodeError:
            ch = {}
        parts = [ch[k] for k in ("extractor", "pnp", "depth_ablation") if ch.get(k)]
        if parts:
            return "/".join(parts)
    return Path(run_dir).name


def find_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Each path that holds a ``tensorboard`` folder, or every such folder's parent below it
    (a sweep directory), in sorted order.

    Raises:
        FileNotFoundError: a path does not exist or holds no run.
    """
    runs: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise FileNotFoundError(f"{p} does not exist")
        found = [p] if (p / "tensorboard").is_dir() else sorted(d.parent for d in p.rglob("tensorboard") if d.is_dir())
        if not found:
            raise FileNotFoundError(f"{p}: no run directory (a folder with tensorboard/) below it")
        runs += found
    return runs


def write_curves(runs: Sequence[str | Path], out: str | Path, labels: Sequence[str] | None = None) -> list[Path]:
    """``<out>.csv`` and ``<out>.png`` for the runs (see the module docstring); returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(labels) if labels is not None else [run_label(r) for r in runs]
    rows, series = [], []
    for run, label in zip(runs, labels):
        sc = read_scalars(run)
        r = curve_rows(sc, label)
        rows += r
        series.append((label, r, sc.get(TRAIN_LOSS_TAG, [])))
    if not rows:
        raise ValueError(f"no validation was logged in {[str(r) for r in runs]}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cols = ["run", "step", "elapsed_s"] + sorted({k for r in rows for k in r} - {"run", "step", "elapsed_s"})
    with out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in cols})
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.2))
    for label, r, loss in series:
        rec = [(x["elapsed_s"] / 60.0, x[RECALL_TAG]) for x in r if x.get(RECALL_TAG) is not None and x.get("elapsed_s") is not None]
        err = [(x["step"], 1000.0 * x[ERROR_TAG]) for x in r if x.get(ERROR_TAG) is not None]
        if rec:
            ax[0].plot(*zip(*rec), marker="o", label=label)
        if err:
            ax[1].plot(*zip(*err), marker="o", label=label)
        if loss:
            ax[2].plot(*zip(*loss), label=label)
    ax[0].set(xlabel="wall time (min)", ylabel="val ADD(-S)@0.1d (%)", title="val recall against wall time")
    ax[1].set(xlabel="step", ylabel="val mean ADD (mm)", title="val error against steps", yscale="log")
    ax[2].set(xlabel="step", ylabel="train loss", title="training loss", yscale="log")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out.with_suffix(".png"), dpi=110)
    plt.close(fig)
    return [out.with_suffix(".csv"), out.with_suffix(".png")]


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories, or sweep directories (all their jobs)")
    ap.add_argument("--out", required=True, help="output path without suffix: writes OUT.csv and OUT.png")
    args = ap.parse_args(argv)
    for p in write_curves(find_runs(args.runs), args.out):
        print(p)


if __name__ == "__main__":
    main()
