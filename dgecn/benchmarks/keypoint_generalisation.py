"""Does the keypoint head generalise? Train an image extractor alone on its own losses and
follow ``kp_vs_centre`` on the training stream and on the validation split.

    python -m dgecn.benchmarks.keypoint_generalisation [--steps 300] [--every 50] [--terms kp]
        [--fixed-batch] [--probe-batches 4] [--csv PATH] [--json PATH] [overrides ...]

The cheapest diagnostics of a keypoint head that does not learn the rotation, in one script:

- ``--fixed-batch``: one batch, again and again. A head that cannot bring its keypoints close
  on a batch it sees every step has a bug in its targets, crops or head, not too little data.
- the default, a stream: the training loader is iterated epoch after epoch (re-shuffled and
  re-augmented, as ``train.py`` sees it). Every ``--every`` steps the next ``--probe-batches``
  batches of the stream are set aside (not trained on) and measured, and so is the whole val
  split. With few training scenes those probe batches show images the head has seen in earlier
  epochs, so a low ``train`` beside a flat ``val`` is a head that memorises its views; with many
  scenes they are mostly new, so ``train`` = ``val`` says the split is not the difference.
- each probe is measured in eval mode (BatchNorm's running statistics, as validation and test
  run) and with the batch's own statistics (``*_batch_stats``, on a throw-away copy of the
  extractor): a gap between the two is BatchNorm, not the head.

``kp_vs_centre`` (``dgecn.losses.keypoint_error_vs_centre``) is L_k's distance over that of the
pose-blind answer, every keypoint at the object's centre: the non-learned reference is 1.0 by
construction, and 0 is exact. The ratio of a probe is the sum of the errors over the sum of
the baselines of all its instances (per object in ``val_per_object``). The extractor is built
and its pretrained backbone loaded as ``train.py`` does (``model=dgecn``, any ``extractor=``
with per-cell keypoints); the optimiser is ``model.optimizer``, gradients are clipped at
``trainer.gradient_clip_val`` and the terms are weighted by ``model.lambdas``. The figures are
wall time on the current machine: compare rows of one run, not runs on different machines.
"""

from __future__ import annotations

import argparse
import copy
import csv
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import torch
from torch import nn

from ..losses import keypoint_error_sums
from .common import build_model, compose_train, configure_program, write_json

__all__ = ["main", "keypoint_ratios", "stream"]

TERMS = ("depth", "seg", "kp", "xyz")


def stream(loader: Iterable[dict]) -> Iterator[dict]:
    """The loader's batches, epoch after epoch (each pass re-shuffles and re-augments)."""
    while True:
        empty = True
        for batch in loader:
            empty = False
            yield batch
        if empty:
            raise ValueError("the training loader yields no batch: the train split is empty")


def keypoint_ratios(extractor: nn.Module, batches: Sequence[dict], batch_stats: bool = False) -> dict:
    """``{"all": ratio, "per_object": {obj_id: ratio}, "instances": n}`` of ``kp_vs_centre`` on
    the GT RoIs of ``batches``, without gradients. ``batch_stats``: BatchNorm normalises with
    each batch's own statistics (train mode) on a copy of ``extractor``, which is left as it was;
    otherwise eval mode (the running statistics)."""
    net = copy.deepcopy(extractor) if batch_stats else extractor
    was_training = net.training
    net.train(batch_stats)
    err_all, base_all, obj_all = [], [], []
    try:
        with torch.no_grad():
            for batch in batches:
                out = net(batch)
                roi, rois = out["roi"], out["rois"]
                mask = net.gt_mask_cells(batch, rois)
                kp_gt = net.gt_keypoint_cells(batch, roi)
                err, base = keypoint_error_sums(net.keypoint_estimates(roi), kp_gt, net.gt_centre_cells(batch, roi), mask)
                err_all.append(err)
                base_all.append(base)
                obj_all.append(rois["obj_id"])
    finally:
        net.train(was_training)
    err, base, obj = torch.cat(err_all), torch.cat(base_all), torch.cat(obj_all)
    ratio = lambda sel: float(err[sel].sum() / base[sel].sum().clamp_min(1e-6))  # noqa: E731
    per = {int(o): ratio(obj == o) for o in obj.unique().tolist() if base[obj == o].sum() > 0}
    return {"all": ratio(torch.ones_like(obj, dtype=torch.bool)), "per_object": per, "instances": int((base > 0).sum())}


def _build(overrides: list[str]):
    cfg = compose_train(["model=dgecn", *overrides])
    dm, model = build_model(cfg, "fit")
    ex = model.extractor
    if not getattr(ex, "keypoint_cells", False):
        raise ValueError(f"extractor={cfg.extractor._target_} gives no per-cell keypoints (keypoint_cells): "
                         "this benchmark is for extractor=dgecn|segdriven")
    return cfg, dm, model, ex


def main(argv: Sequence[str] | None = None) -> dict:
    from hydra.utils import instantiate

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=300, help="optimiser steps (default 300)")
    p.add_argument("--every", type=int, default=50, help="measure the probes every this many steps (default 50)")
    p.add_argument("--terms", default="kp", help="comma-separated loss terms trained: kp, seg, depth, xyz (extractor.xyz_aux=true) (default kp)")
    p.add_argument("--fixed-batch", action="store_true", help="train on the first batch only (can the head fit it at all?)")
    p.add_argument("--probe-batches", type=int, default=4, help="training batches set aside per measurement (default 4)")
    p.add_argument("--csv", type=Path, help="write one row per measurement here")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. extractor/backbone=efficientnet_lite0 data.synth.scenes=256")
    a = p.parse_args(argv)
    terms = [t.strip() for t in a.terms.split(",") if t.strip()]
    bad = sorted(set(terms) - set(TERMS))
    if bad or not terms:
        p.error(f"--terms: unknown {bad or terms}; expected a comma-separated subset of {list(TERMS)}")
    if a.steps < 1 or a.every < 1 or a.probe_batches < 1:
        p.error("--steps, --every and --probe-batches must be >= 1")
    torch.manual_seed(a.seed)
    cfg, dm, model, ex = _build(list(a.overrides))
    params = [q for q in ex.parameters() if q.requires_grad]
    opt = instantiate(cfg.model.optimizer)(params)
    clip = cfg.trainer.get("gradient_clip_val")
    lam = model.lambdas
    val = list(dm.val_dataloader())
    if not val:
        raise ValueError("the val split is empty: this benchmark measures the head on it (data.val_split)")
    batches = stream(dm.train_dataloader())
    fixed = next(batches) if a.fixed_batch else None
    rows, window, train_seconds = [], [], 0.0
    ex.train()
    for step in range(1, a.steps + 1):
        batch = fixed if fixed is not None else next(batches)
        start = time.perf_counter()
        found = ex.losses(ex(batch), batch)
        missing = [t for t in terms if f"loss_{t}" not in found]
        if missing:
            raise ValueError(f"--terms {missing}: this extractor has no such loss (it gives {sorted(found)})")
        loss = sum(lam[t] * found[f"loss_{t}"] for t in terms)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if clip:
            torch.nn.utils.clip_grad_norm_(params, float(clip))
        opt.step()
        train_seconds += time.perf_counter() - start
        window.append((float(loss.detach()), float(found["kp_vs_centre"])))
        if step % a.every and step != a.steps:
            continue
        probe = [fixed] if fixed is not None else [next(batches) for _ in range(a.probe_batches)]
        tr, tr_bs = keypoint_ratios(ex, probe), keypoint_ratios(ex, probe, batch_stats=True)
        va, va_bs = keypoint_ratios(ex, val), keypoint_ratios(ex, val, batch_stats=True)
        row = {"step": step, "train_seconds": round(train_seconds, 2),
               "loss": sum(w[0] for w in window) / len(window), "train_step": sum(w[1] for w in window) / len(window),
               "train": tr["all"], "train_batch_stats": tr_bs["all"], "val": va["all"], "val_batch_stats": va_bs["all"],
               "val_per_object": va["per_object"]}
        rows.append(row)
        window = []
        print(f"step {step:5d} ({train_seconds:7.1f} s training): kp_vs_centre  at its step {row['train_step']:.3f} | "
              f"train probe {row['train']:.3f} (batch stats {row['train_batch_stats']:.3f}) | val {row['val']:.3f} "
              f"(batch stats {row['val_batch_stats']:.3f}) | val per object "
              + " ".join(f"{o}:{r:.2f}" for o, r in sorted(row["val_per_object"].items())), flush=True)
    result = {"rows": rows, "reference": {"pose_blind": 1.0, "exact": 0.0}, "terms": terms, "fixed_batch": a.fixed_batch,
              "steps": a.steps, "threads": torch.get_num_threads(), "overrides": list(a.overrides)}
    if a.csv is not None:
        a.csv.parent.mkdir(parents=True, exist_ok=True)
        objs = sorted({o for r in rows for o in r["val_per_object"]})
        with a.csv.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "train_seconds", "loss", "train_step", "train", "train_batch_stats", "val", "val_batch_stats",
                        *[f"val_obj_{o}" for o in objs]])
            for r in rows:
                w.writerow([r["step"], r["train_seconds"], f"{r['loss']:.5f}", *(f"{r[k]:.4f}" for k in ("train_step", "train", "train_batch_stats", "val", "val_batch_stats")),
                            *(f"{r['val_per_object'][o]:.4f}" if o in r["val_per_object"] else "" for o in objs)])
        print(f"wrote {a.csv}")
    write_json(a.json, result)
    return result


if __name__ == "__main__":
    configure_program()
    main()
