"""Evaluate any BOP results CSV with the paper's metrics.

    dgecn-evaluate-bop --root DATASET --results RESULTS.csv [--dataset lmo|ycbv|synth] --out DIR
    python -m datamodules.evaluate_bop ...       (the same)

Needs ``models_eval/`` (+ ``models_info.json``), and per test scene ``scene_gt.json`` and
``scene_camera.json``, plus the targets (``test_targets_bop19.json`` or ``--targets FILE``: a BOP
targets JSON, or a keyframe list with one ``SCENE/IMAGE`` per line such as PoseCNN's 2949 YCB-V
keyframes). Where the split also has its depth images (``SCENE/depth/``), AR_VSD is computed
too (each pose rendered; ``--no-vsd`` skips it).

For each target (scene, image, object, ``inst_count``) the ``inst_count`` highest-scored
estimates of that object in that image are matched greedily, in score order, to the GT
instance with the smallest ADD(-S); GT instances left without an estimate count as failures.
ADD-S (and the symmetric REP, the minimum over the symmetries in ``models_info.json``) is used
for the dataset's symmetric objects. Writes ``DIR/metrics.json`` and ``DIR/table.md`` and prints
the table.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dgecn.geometry import symmetry_transforms
from dgecn.metrics import MEDIAN_KEYS, PART_KEYS, RECALL_KEYS, PoseMetrics, add, adi
from dgecn.metrics.bop19 import match_counts, mspd, mspd_thresholds, mssd, mssd_thresholds
from dgecn.metrics.vsd import VSD_TAUS, VSD_THETAS, vsd
from dgecn.objects import ObjectModel

from . import bop_io
from .bop_datasets import DATASETS, get_dataset_info

log = logging.getLogger(__name__)

__all__ = ["evaluate_bop_results", "load_targets", "format_table", "main"]


def load_targets(path: Path, root: Path, split: str) -> list[dict]:
    """BOP targets JSON, or a keyframe list (``SCENE/IMAGE`` per line: every GT object of
    those images becomes a target with its instance count)."""
    if path.suffix == ".json":
        return bop_io.load_test_targets(path)
    if not path.is_file():
        raise bop_io.BOPFormatError(f"{path}: targets file not found")
    targets = []
    gt_cache: dict[int, dict] = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        try:
            scene_id, im_id = (int(x) for x in line.split("/"))
        except ValueError as e:
            raise bop_io.BOPFormatError(f"{path}: line {n}: expected SCENE/IMAGE, got {line!r}") from e
        if scene_id not in gt_cache:
            gt_cache[scene_id] = bop_io.load_scene_gt(root / split / f"{scene_id:06d}" / "scene_gt.json")
        if im_id not in gt_cache[scene_id]:
            raise bop_io.BOPFormatError(f"{path}: line {n}: image {im_id} not in scene {scene_id}'s scene_gt.json")
        counts: dict[int, int] = defaultdict(int)
        for g in gt_cache[scene_id][im_id]:
            counts[g["obj_id"]] += 1
        targets += [{"scene_id": scene_id, "im_id": im_id, "obj_id": o, "inst_count": c} for o, c in sorted(counts.items())]
    return targets


def _object_models(root: Path, models_dir: str, obj_ids: list[int], symmetric: set[int], names: dict[int, str]) -> dict[int, ObjectModel]:
    info_path = root / models_dir / "models_info.json"
    info = bop_io.load_models_info(info_path)
    objects = {}
    for oid in obj_ids:
        if oid not in info:
            raise bop_io.BOPFormatError(f"{info_path}: object {oid} (in the targets) is missing")
        mesh = bop_io.load_model(root / models_dir / f"obj_{oid:06d}.ply")
        sym_R, sym_t = symmetry_transforms(info[oid]["symmetries_discrete"], info[oid]["symmetries_continuous"])
        objects[oid] = ObjectModel(
            obj_id=oid,
            points=torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float64),
            diameter=info[oid]["diameter"],
            symmetric=oid in symmetric,
            sym_R=sym_R,
            sym_t=sym_t,
            name=names.get(oid, str(oid)),
        )
    return objects


def _render_meshes(root: Path, models_dir: str, obj_ids: list[int]) -> dict:
    """The models as renderer meshes (for VSD; their colour is not used)."""
    from .render import Mesh

    out = {}
    for oid in obj_ids:
        m = bop_io.load_model(root / models_dir / f"obj_{oid:06d}.ply")
        if len(m.faces) == 0:
            raise bop_io.BOPFormatError(f"{root / models_dir / f'obj_{oid:06d}.ply'}: VSD renders the model and needs its faces; it has none")
        out[oid] = Mesh(np.asarray(m.vertices), np.asarray(m.faces), np.zeros((len(m.vertices), 3)))
    return out


class _StageClock:
    """Seconds per stage into ``out`` (a no-op when ``out`` is None)."""

    def __init__(self, out: dict[str, float] | None) -> None:
        self.out, self.t = out, time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        if self.out is not None:
            self.out[stage] = self.out.get(stage, 0.0) + now - self.t
        self.t = now


_CTX: dict[str, Any] = {}  # the evaluation's read-only context (sent once to each worker)


def _init_worker(ctx: dict[str, Any]) -> None:
    torch.set_num_threads(1)
    _CTX.update(ctx)


def _evaluate_targets(tgts: list[dict]) -> tuple[dict[str, torch.Tensor], dict[int, dict[str, np.ndarray]], dict[int, int]]:
    """Match and score a chunk of targets: the per-instance errors (``PoseMetrics.errors``), and
    the BOP19 hits and target counts per object."""
    c = _CTX
    objects, scenes, estimates, root, split, tgt_path = c["objects"], c["scenes"], c["estimates"], c["root"], c["split"], c["tgt_path"]
    metric = PoseMetrics(objects, image_width=c["image_width"], bop19=False)  # the BOP19 recalls need BOP's own matching, below
    th_mspd = mspd_thresholds(c["image_width"])
    bop_hits: dict[int, dict[str, np.ndarray]] = {}
    bop_n: dict[int, int] = defaultdict(int)
    for t in tgts:
        sid, iid, oid, count = t["scene_id"], t["im_id"], t["obj_id"], t["inst_count"]
        scene_gt, scene_cam = scenes[sid]
        if iid not in scene_gt or iid not in scene_cam:
            raise bop_io.BOPFormatError(f"{root / split / f'{sid:06d}'}: image {iid} of the targets is not in scene_gt.json/scene_camera.json")
        gts = [g for g in scene_gt[iid] if g["obj_id"] == oid]
        if len(gts) < count:
            raise bop_io.BOPFormatError(f"{tgt_path}: scene {sid} image {iid} object {oid} has inst_count {count} but only {len(gts)} GT instances")
        ests = sorted(estimates.get((sid, iid, oid), []), key=lambda r: -r.score)[:count]
        o = objects[oid]
        K = torch.as_tensor(scene_cam[iid]["K"], dtype=torch.float64)
        R_gt = torch.as_tensor(np.stack([g["R"] for g in gts]), dtype=torch.float64)
        t_gt = torch.as_tensor(np.stack([g["t"] for g in gts]), dtype=torch.float64)
        free = list(range(len(gts)))
        R_pred = torch.eye(3, dtype=torch.float64).repeat(count, 1, 1)
        t_pred = torch.zeros(count, 3, dtype=torch.float64)
        gt_rows, valid = [], torch.zeros(count, dtype=torch.bool)
        for k, e in enumerate(ests):
            R_e = torch.as_tensor(e.R, dtype=torch.float64)[None].expand(len(free), 3, 3)
            t_e = torch.as_tensor(e.t, dtype=torch.float64)[None].expand(len(free), 3)
            if o.symmetric:
                err = adi(R_e, t_e, R_gt[free], t_gt[free], o.points, index=metric.point_index(oid))
            else:
                err = add(R_e, t_e, R_gt[free], t_gt[free], o.points)
            j = free.pop(int(err.argmin()))
            gt_rows.append(j)
            R_pred[k], t_pred[k], valid[k] = R_e[0], t_e[0], True
        # BOP 2019: MSSD / MSPD of every kept estimate against every GT instance, matched
        # greedily per threshold
        hits = bop_hits.setdefault(oid, {"mssd": np.zeros(len(th_mspd)), "mspd": np.zeros(len(th_mspd))})
        bop_n[oid] += count
        if ests:
            E, G = len(ests), len(gts)
            R_all = torch.as_tensor(np.stack([e.R for e in ests]), dtype=torch.float64).repeat_interleave(G, 0)
            t_all = torch.as_tensor(np.stack([e.t for e in ests]), dtype=torch.float64).repeat_interleave(G, 0)
            R_g, t_g = R_gt.repeat(E, 1, 1), t_gt.repeat(E, 1)
            sym = (o.sym_R.double(), o.sym_t.double())
            e_mssd = mssd(R_all, t_all, R_g, t_g, o.points, *sym).view(E, G).numpy()
            e_mspd = mspd(R_all, t_all, R_g, t_g, K.expand(E * G, 3, 3), o.points, *sym).view(E, G).numpy()
            hits["mssd"] += match_counts(e_mssd, mssd_thresholds(o.diameter))
            hits["mspd"] += match_counts(e_mspd, th_mspd)
            if c.get("vsd_delta") is not None:
                hits.setdefault("vsd", np.zeros((len(VSD_TAUS), len(VSD_THETAS))))
                e_vsd = _vsd_errors(sid, iid, oid, ests, R_gt.numpy(), t_gt.numpy(), K.numpy())  # (E, G, taus)
                hits["vsd"] += np.stack([match_counts(e_vsd[:, :, k], np.asarray(VSD_THETAS)) for k in range(len(VSD_TAUS))])
        elif c.get("vsd_delta") is not None:
            hits.setdefault("vsd", np.zeros((len(VSD_TAUS), len(VSD_THETAS))))
        # GT instances without an estimate: failures
        gt_rows += free[: count - len(ests)]
        rows = torch.as_tensor(gt_rows)
        metric.update(torch.full((count,), oid), R_pred, t_pred, R_gt[rows], t_gt[rows], K.expand(count, 3, 3), valid)
    return metric.errors(), bop_hits, dict(bop_n)


def _vsd_errors(sid: int, iid: int, oid: int, ests: list, R_gt: np.ndarray, t_gt: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(E, G, len(VSD_TAUS))`` e_VSD of every kept estimate against every GT instance: the
    object rendered alone at each pose, against the test image's depth."""
    c = _CTX
    if c.get("renderer") is None:
        from .render import make_renderer

        c["renderer"] = make_renderer("auto")
    key = (sid, iid)
    if c.get("depth_key") != key:  # the targets come image by image: one depth image in memory
        sdir = c["root"] / c["split"] / f"{sid:06d}"
        c["depth_key"], c["depth"] = key, bop_io.load_depth(sdir / "depth" / f"{iid:06d}.png", c["scenes"][sid][1][iid]["depth_scale"])
    depth_test, mesh, rend = c["depth"], c["meshes"][oid], c["renderer"]
    size = (depth_test.shape[1], depth_test.shape[0])
    d_gt = [rend.render([mesh], [(R, t)], K, size).depth for R, t in zip(R_gt, t_gt)]
    d_est = [rend.render([mesh], [(np.asarray(e.R), np.asarray(e.t))], K, size).depth for e in ests]
    diameter = c["objects"][oid].diameter
    return np.array([[vsd(de, dg, depth_test, K, diameter, c["vsd_delta"]) for dg in d_gt] for de in d_est]).reshape(len(ests), len(d_gt), len(VSD_TAUS))


def split_has_depth(root: Path, split: str, tgts: list[dict]) -> bool:
    """Whether every target image has its depth image (``SPLIT/SCENE/depth/IMAGE.png``)."""
    return all((root / split / f"{t['scene_id']:06d}" / "depth" / f"{t['im_id']:06d}.png").is_file() for t in tgts)


def _add_bop19_recalls(summary: dict, hits: dict[int, dict[str, np.ndarray]], n: dict[int, int]) -> None:
    """``ar_mssd``, ``ar_mspd`` (and ``ar_vsd`` when computed) and ``ar`` (their mean) in
    percent per object, and pooled over all targets in ``mean`` (BOP's dataset score)."""
    kinds = ("mssd", "mspd", "vsd") if any("vsd" in h for h in hits.values()) else ("mssd", "mspd")
    tot = dict.fromkeys(kinds, 0.0)
    for oid, h in hits.items():
        row = summary["per_object"].setdefault(str(oid), {})
        for k in kinds:
            row[f"ar_{k}"] = 100.0 * float(h[k].mean()) / n[oid] if n[oid] else 0.0
            tot[k] += float(h[k].mean())
        row["ar"] = sum(row[f"ar_{k}"] for k in kinds) / len(kinds)
    total = sum(n.values())
    if total:
        for k in kinds:
            summary["mean"][f"ar_{k}"] = 100.0 * tot[k] / total
        summary["mean"]["ar"] = sum(summary["mean"][f"ar_{k}"] for k in kinds) / len(kinds)


def _progress(items, show: bool, what: str, total: int | None = None):
    if not show:
        return items
    from rich.progress import track

    return track(items, description=what, transient=True, total=total)


def evaluate_bop_results(
    root: str | Path,
    results: str | Path,
    dataset: str | None = None,
    targets: str | Path | None = None,
    split: str | None = None,
    models_dir: str = "models_eval",
    progress: bool = False,
    timings: dict[str, float] | None = None,
    workers: int = 1,
    vsd: bool | None = None,
    vsd_delta: float = 0.015,
) -> dict:
    """Evaluate a results CSV; returns ``{"per_object", "mean", "names", "symmetric", "n_targets",
    "warnings"}``.

    ``dataset`` (``lmo``, ``ycbv``, ``synth``) gives the object names and the ADD-S set; ``None``
    takes them from ``models_info.json`` (the objects with symmetries are the ADD-S set).
    Estimates of objects that are not among the targets' objects, and exact duplicate rows, are
    reported in ``warnings`` (and logged), never dropped silently.

    ``vsd``: compute AR_VSD (the object rendered at each pose against the split's depth images,
    BOP19's ``delta`` = ``vsd_delta`` metres); ``None`` = when every target image has a depth
    image. ``ar`` is then the mean of AR_MSSD, AR_MSPD and AR_VSD, as in BOP 2019.

    ``workers > 1`` scores chunks of the targets in that many worker processes (same result).
    ``progress`` shows a progress bar over the targets; ``timings``, if given, receives the
    seconds spent per stage (targets, results, models, gt, matching + errors, summary).
    """
    clock = _StageClock(timings)
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--root {root}: not a directory (expected a BOP dataset with models_eval/ and {split or 'test'}/)")
    ds = get_dataset_info(dataset) if dataset else None
    split = split or (ds.test_split if ds else "test")
    tgt_path = Path(targets) if targets else root / "test_targets_bop19.json"
    tgts = load_targets(tgt_path, root, split)
    clock.lap("targets")
    estimates: dict[tuple[int, int, int], list[bop_io.BOPResult]] = defaultdict(list)
    obj_ids = sorted({t["obj_id"] for t in tgts})
    rows = bop_io.load_bop_results(results)
    seen: set[tuple] = set()
    unknown: dict[int, int] = defaultdict(int)
    duplicates = 0
    for r in rows:
        if r.obj_id not in obj_ids:
            unknown[r.obj_id] += 1
            continue
        key = (r.scene_id, r.im_id, r.obj_id, r.score, tuple(np.round(r.R, 9).ravel()), tuple(np.round(r.t, 9)))
        duplicates += key in seen
        seen.add(key)
        estimates[(r.scene_id, r.im_id, r.obj_id)].append(r)
    warnings = []
    if unknown:
        warnings.append(f"{results}: {sum(unknown.values())} estimates of objects {sorted(unknown)} that no target has (the targets' objects are {obj_ids}); ignored")
    if duplicates:
        warnings.append(f"{results}: {duplicates} rows repeat another row exactly (each counts as its own estimate, as in the BOP toolkit)")
    for w in warnings:
        log.warning(w)
    clock.lap("results")
    if ds is not None:
        symmetric, names = set(ds.symmetric), ds.names
    else:
        info = bop_io.load_models_info(root / models_dir / "models_info.json")
        symmetric = {o for o in obj_ids if o in info and (len(info[o]["symmetries_discrete"]) or len(info[o]["symmetries_continuous"]))}
        names = {}
    objects = _object_models(root, models_dir, obj_ids, symmetric, names)
    image_width = bop_io.dataset_image_width(root)
    clock.lap("models")
    scenes: dict[int, tuple[dict, dict]] = {}
    for sid in sorted({t["scene_id"] for t in tgts}):
        sdir = root / split / f"{sid:06d}"
        scenes[sid] = (bop_io.load_scene_gt(sdir / "scene_gt.json"), bop_io.load_scene_camera(sdir / "scene_camera.json"))
    clock.lap("gt")
    if vsd is None:
        vsd = split_has_depth(root, split, tgts)
        if not vsd:
            log.info("%s: no depth images for every target image; AR_VSD is not computed", root / split)
    elif vsd and not split_has_depth(root, split, tgts):
        raise FileNotFoundError(f"--vsd needs the depth image of every target image ({root / split}/SCENE/depth/IMAGE.png); some are missing")
    meshes = _render_meshes(root, models_dir, obj_ids) if vsd else {}
    clock.lap("models")
    _CTX.update(objects=objects, scenes=scenes, estimates=estimates, root=root, split=split, tgt_path=tgt_path, image_width=image_width,
                vsd_delta=vsd_delta if vsd else None, meshes=meshes, renderer=None)
    n_chunks = max(1, min(len(tgts), 8 * workers if workers > 1 else (50 if progress else 1)))
    chunks = [tgts[i * len(tgts) // n_chunks : (i + 1) * len(tgts) // n_chunks] for i in range(n_chunks)]
    if workers > 1:
        import multiprocessing as mp

        # spawn, not fork: a forked child of a process whose OpenMP pool is running (torch) can hang
        with mp.get_context("spawn").Pool(workers, initializer=_init_worker, initargs=(dict(_CTX),)) as pool:
            parts = list(_progress(pool.imap(_evaluate_targets, chunks), progress, "evaluating targets", total=len(chunks)))
    else:
        parts = [_evaluate_targets(ch) for ch in _progress(chunks, progress, "evaluating targets")]
    _CTX.clear()
    metric = PoseMetrics(objects, image_width=image_width, bop19=False)
    bop_hits: dict[int, dict[str, np.ndarray]] = {}
    bop_n: dict[int, int] = defaultdict(int)
    errors_all: dict[str, list[torch.Tensor]] = defaultdict(list)
    for errors, hits, n in parts:
        for k, v in errors.items():
            errors_all[k].append(v)
        for oid, h in hits.items():
            acc = bop_hits.setdefault(oid, {k: np.zeros_like(v) for k, v in h.items()})
            for k, v in h.items():
                acc[k] += v
        for oid, k in n.items():
            bop_n[oid] += k
    clock.lap("matching + errors")
    out = metric.summarize({k: torch.cat(v) for k, v in errors_all.items()})
    _add_bop19_recalls(out, bop_hits, bop_n)
    clock.lap("summary")
    return {
        "per_object": out["per_object"],
        "mean": out["mean"],
        "names": {str(k): o.label for k, o in objects.items()},
        "symmetric": sorted(k for k, o in objects.items() if o.symmetric),
        "n_targets": len(tgts),
        "warnings": warnings,
    }


_ROW_NAMES = {
    "ad_0.02d": "ADD(-S) 0.02d",
    "ad_0.05d": "ADD(-S) 0.05d",
    "ad_0.1d": "ADD(-S) 0.1d",
    "ad_0.1d_rot": "ADD(-S) 0.1d, rotation alone (GT t)",
    "ad_0.1d_trans": "ADD(-S) 0.1d, translation alone (GT R)",
    "rep_5px": "REP@5px",
    "auc_adds": "AUC ADD-S",
    "auc_ad": "AUC ADD(-S)",
    "ar_mssd": "AR_MSSD (BOP19)",
    "ar_mspd": "AR_MSPD (BOP19)",
    "ar_vsd": "AR_VSD (BOP19)",
    "ar": "AR (BOP19)",
    "re_median": "median rotation error (deg)",
    "te_median": "median translation error (mm)",
    "tz_median": "median depth error (mm)",
    "n": "instances",
}
#: display units of the median errors (radians / metres inside): degrees and millimetres
_ROW_SCALE = {"re_median": 180.0 / math.pi, "te_median": 1000.0, "tz_median": 1000.0}


def format_table(summary: dict) -> str:
    """Markdown table in the paper's layout: objects as columns ("(s)" = symmetric), then Mean."""
    oids = list(summary["per_object"])
    sym = {str(s) for s in summary.get("symmetric", [])}
    names = summary.get("names", {})
    header = ["Metric"] + [names.get(o, o) + (" (s)" if o in sym else "") for o in oids] + ["Mean"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    keys = [k for k in RECALL_KEYS if k != "n"] + [k for k in ("ar_mssd", "ar_mspd", "ar_vsd", "ar", *PART_KEYS, *MEDIAN_KEYS) if k in summary["mean"]] + ["n"]
    for key in keys:
        scale = _ROW_SCALE.get(key, 1.0)
        vals = [scale * summary["per_object"][o].get(key, float("nan")) for o in oids] + [scale * summary["mean"].get(key, float("nan"))]
        cells = [str(int(v)) if key == "n" else f"{v:.1f}" for v in vals]
        lines.append("| " + " | ".join([_ROW_NAMES[key]] + cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="dgecn-evaluate-bop", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="BOP dataset root (holds models_eval/ and the test split)")
    p.add_argument("--results", required=True, help="BOP results CSV (scene_id,im_id,obj_id,score,R,t,time)")
    p.add_argument("--dataset", default=None, choices=sorted(DATASETS),
                   help="names and ADD-S set of a known dataset (default: from models_info.json, symmetric = objects with symmetries)")
    p.add_argument("--out", required=True, help="output directory for metrics.json and table.md")
    p.add_argument("--targets", default=None, help="targets JSON or keyframe list (default ROOT/test_targets_bop19.json)")
    p.add_argument("--split", default=None, help="test split folder (default: test)")
    p.add_argument("--models-dir", default="models_eval")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--workers", type=int, default=1, help="processes scoring the targets (default 1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--vsd", dest="vsd", action="store_true", default=None, help="compute AR_VSD (default: when the split has depth images)")
    g.add_argument("--no-vsd", dest="vsd", action="store_false", help="do not compute AR_VSD")
    p.add_argument("--vsd-delta", type=float, default=15.0, help="VSD visibility tolerance delta, millimetres (BOP19: 15)")
    a = p.parse_args(argv)
    try:
        summary = evaluate_bop_results(a.root, a.results, a.dataset, a.targets, a.split, a.models_dir, progress=not a.no_progress, workers=a.workers,
                                       vsd=a.vsd, vsd_delta=a.vsd_delta / 1000.0)
    except (bop_io.BOPFormatError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps({"per_object": summary["per_object"], "mean": summary["mean"], "warnings": summary["warnings"]}, indent=2))
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    table = format_table(summary)
    (out / "table.md").write_text(table)
    print(table)
    print(f"wrote {out / 'metrics.json'} and {out / 'table.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
