"""Is it the head or the keypoints? A trained extractor's rotation from its PnP head against
non-learned PnP on the same keypoint hypotheses and against the best hypothesis per keypoint.

    python -m dgecn.benchmarks.keypoint_hypotheses --ckpt CKPT [--split test|val] [--batches N]
        [--jitter J [--jitter-amp A]] [--json PATH] [overrides ...]

On the split's GT RoIs (the datamodule's boxes, so that detection is not part of it), each
instance's correspondences are turned into a rotation five ways, and each is scored as
``eval.py`` scores a pose's rotation: ADD(-S)@0.1d of the estimated rotation with the GT
translation (``ad_0.1d_rot``, per object and the mean over objects) and the median rotation
error over the object's symmetries (``re_median``, degrees):

- ``head``: the model's PnP head on the correspondences (no ``model.test_refine``);
- ``top1``: EPnP + Levenberg-Marquardt (OpenCV) on each keypoint's highest-weighted hypothesis;
- ``centroid``: the same on each keypoint's weight-averaged hypothesis;
- ``oracle``: the same on each keypoint's hypothesis closest to the GT projection. It reads the
  GT, so no selection from these hypotheses can do better: it bounds what a better head or
  better confidences could gain without better keypoints;
- ``gt``: the same on the GT projections (the solver's own check: 100 %, 0 degrees).

It also prints the keypoints' image errors (pixels, mean over keypoints and instances) of the
top-1, centroid and oracle hypotheses, and the clouds' spread (the weighted RMS distance of the
hypotheses to their centroid). A centroid error well above ``spread / sqrt(M)`` is a cloud
whose hypotheses agree on the wrong place: the network's belief, not its noise. And the
centroids' residual to the pose solved from them: small beside their error to the GT, the
keypoints of an instance agree with one another on a wrong pose (no robust estimator can
reject them), large, they contradict each other. The pixel errors of a symmetric object's
keypoints include its symmetry's ambiguity (its GT keypoints are those of one of the equivalent
poses), which its rotation score (ADD-S, the symmetries) forgives.

For extractors whose hypotheses are keypoints (every hypothesis of a group has the group's 3D
point: ``extractor=dgecn|segdriven|pvnet``); dense extractors (``gdrnet``) are refused.

Would test-time augmentation help? With ``--jitter J`` each GT RoI is also read ``J`` more times,
its centre shifted and its side scaled by up to ``--jitter-amp`` of the side (the training's
dynamic zoom-in, ``jitter_rois``), and two more rotations are scored: ``tta_centroid`` (EPnP + LM
on each keypoint's centroid averaged over the ``J + 1`` readings) and ``tta_head`` (the head on
the ``M`` highest-weighted of all the readings' hypotheses, ``pool_hypotheses``). The pixels gain
``jitter_spread``: the RMS distance of a keypoint's centroids over the readings to their mean.
A spread many times smaller than the centroids' error is a belief that does not depend on the
crop, which averaging crops cannot remove.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from ..extractors.base import Correspondences
from ..geometry import project, transform
from ..metrics import PoseMetrics
from ..modules.base import pose_targets
from ..pnp.base import PoseEstimate
from ..pnp.ransac_epnp import checked_pose
from .common import build_model, compose_train, configure_program, write_json

__all__ = ["METHODS", "TTA_METHODS", "jitter_rois", "jitter_spread", "keypoint_aggregates", "keypoint_errors", "pool_hypotheses",
           "reprojection_residual", "solve_keypoints", "main"]

#: the rotations compared, in the order printed
METHODS = ("head", "top1", "centroid", "oracle", "gt")
#: ... and with ``--jitter``
TTA_METHODS = ("tta_centroid", "tta_head")


def _hypothesis_weights(weight: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(N, G, M)``: the valid hypotheses' weights (negative ones as 0); a keypoint whose valid
    hypotheses all weigh 0 weighs them alike (its centroid is their plain mean)."""
    w = weight.clamp_min(0.0) * valid
    return torch.where(w.sum(-1, keepdim=True) > 0, w, valid.to(w.dtype))


def keypoint_aggregates(x2d: torch.Tensor, weight: torch.Tensor, valid: torch.Tensor, gt2d: torch.Tensor) -> dict[str, torch.Tensor]:
    """One 2D point per keypoint from its hypotheses.

    Args:
        x2d: ``(N, G, M, 2)`` pixel hypotheses; weight: ``(N, G, M)`` (negative counts as 0);
        valid: ``(N, G, M)`` bool; gt2d: ``(N, G, 2)`` pixels, the GT projections.

    Returns:
        ``{"top1", "centroid", "oracle", "gt"}`` -> ``(N, G, 2)`` pixels: the valid hypothesis
        of the highest weight, the weighted mean of the valid ones (their plain mean where all
        weigh 0), the valid one closest to ``gt2d``, and ``gt2d``. NaN where a keypoint has no
        valid hypothesis.
    """
    N, G, M, _ = x2d.shape
    v = valid.bool()
    w = _hypothesis_weights(weight, v)
    pick = lambda idx: torch.gather(x2d, 2, idx[..., None, None].expand(N, G, 1, 2))[:, :, 0]  # noqa: E731 - (N, G) -> (N, G, 2)
    top1 = pick(weight.masked_fill(~v, -math.inf).argmax(-1))
    centroid = (x2d * w[..., None]).sum(2) / w.sum(-1, keepdim=True).clamp_min(1e-12)
    dist = (x2d - gt2d[:, :, None]).norm(dim=-1).masked_fill(~v, math.inf)
    oracle = pick(dist.argmin(-1))
    none = ~v.any(-1, keepdim=True)  # (N, G, 1)
    nan = torch.tensor(float("nan"), dtype=x2d.dtype, device=x2d.device)
    return {k: torch.where(none, nan, p) for k, p in (("top1", top1), ("centroid", centroid), ("oracle", oracle))} | {"gt": gt2d}


def keypoint_errors(x2d: torch.Tensor, weight: torch.Tensor, valid: torch.Tensor, points: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Per-instance image errors (pixels, mean over the keypoints that have hypotheses).

    Args: as ``keypoint_aggregates``; ``points``: its result.

    Returns:
        ``(N,)`` tensors: ``top1``, ``centroid``, ``oracle`` (distance to ``points["gt"]``) and
        ``spread`` (each cloud's weighted RMS distance to its centroid); NaN for an instance
        with no hypothesis at all.
    """
    gt = points["gt"]
    out = {k: (points[k] - gt).norm(dim=-1).nanmean(-1) for k in ("top1", "centroid", "oracle")}
    v = valid.bool()
    w = _hypothesis_weights(weight, v)
    sq = ((x2d - points["centroid"][:, :, None]).pow(2).sum(-1) * w).sum(-1) / w.sum(-1).clamp_min(1e-12)  # (N, G)
    sq = torch.where(v.any(-1), sq, torch.full_like(sq, float("nan")))
    out["spread"] = sq.sqrt().nanmean(-1)
    return out


def jitter_rois(rois: Mapping[str, torch.Tensor], amp: float, generator: torch.Generator) -> dict[str, torch.Tensor]:
    """The RoIs with each centre shifted by ``U(-amp, amp) x side`` per axis and each side scaled
    by ``1 + U(-amp, amp)`` (the dynamic zoom-in of training); every other entry as given.

    Args:
        rois: ``roi_center (n, 2)`` and ``roi_scale (n,)`` pixels, plus any other keys;
        amp: in [0, 1); generator: the draws' source.
    """
    if not 0.0 <= amp < 1.0:
        raise ValueError(f"--jitter-amp must be in [0, 1), got {amp}")
    c, s = rois["roi_center"], rois["roi_scale"]
    u = torch.rand(s.shape[0], 3, generator=generator).to(s) * 2 - 1
    return {**rois, "roi_center": c + amp * u[:, :2] * s[:, None], "roi_scale": s * (1 + amp * u[:, 2])}


def pool_hypotheses(readings: Sequence[Correspondences]) -> Correspondences:
    """One ``Correspondences`` from several readings of the same instances: per keypoint the ``M``
    valid hypotheses of the highest weight among all of theirs (``M`` of the first reading), with
    their 3D points and features; the first reading's RoI, intrinsics and dense form.

    Args:
        readings: ``Correspondences`` of the same ``N`` instances and ``G`` groups, ``x2d`` in the
            same image (e.g. the RoI and jittered copies of it).
    """
    first = readings[0]
    M = first.x2d.shape[2]
    cat = lambda name: torch.cat([getattr(r, name) for r in readings], 2)  # noqa: E731 - (N, G, J*M, ...)
    valid = cat("valid")
    idx = cat("weight").masked_fill(~valid.bool(), -math.inf).topk(M, dim=2).indices  # (N, G, M)
    take = lambda t: torch.gather(t, 2, idx.reshape(*idx.shape, *([1] * (t.dim() - 3))).expand(*idx.shape, *t.shape[3:]))  # noqa: E731
    pooled = {name: take(cat(name)) for name in ("x2d", "x3d", "weight", "valid")}
    if first.feat is not None:
        pooled["feat"] = take(cat("feat"))
    return dataclasses.replace(first, **pooled, inlier=None)


def jitter_spread(centroids: torch.Tensor) -> torch.Tensor:
    """``(N,)`` pixels: per keypoint the RMS distance of its centroids over the readings
    ``centroids (J, N, G, 2)`` to their mean, averaged over the keypoints (NaN ones left out)."""
    mean = centroids.nanmean(0)
    return (centroids - mean).pow(2).sum(-1).nanmean(0).sqrt().nanmean(-1)


def solve_keypoints(x3d: torch.Tensor, x2d: torch.Tensor, K: torch.Tensor) -> PoseEstimate:
    """EPnP, then Levenberg-Marquardt (OpenCV), on each instance's keypoints.

    Args:
        x3d: ``(N, G, 3)`` model points, metres; x2d: ``(N, G, 2)`` pixels (NaN rows are left
        out); K: ``(N, 3, 3)``.

    Returns:
        ``PoseEstimate`` (``valid`` false where fewer than 4 keypoints are left or the solve
        fails: a non-finite or behind-camera pose).
    """
    a, b, k = (x.detach().double().cpu().numpy() for x in (x3d, x2d, K))
    N = a.shape[0]
    Rs, ts, oks = np.tile(np.eye(3), (N, 1, 1)), np.zeros((N, 3)), np.zeros(N, dtype=bool)
    for i in range(N):
        m = np.isfinite(b[i]).all(-1)
        if m.sum() < 4:
            continue
        p3, p2 = np.ascontiguousarray(a[i][m]), np.ascontiguousarray(b[i][m])
        try:
            ok, rvec, tvec = cv2.solvePnP(p3, p2, k[i], None, flags=cv2.SOLVEPNP_EPNP)
            if not ok:
                continue
            rvec, tvec = cv2.solvePnPRefineLM(p3, p2, k[i], None, rvec, tvec)
        except cv2.error:
            continue
        Rs[i], ts[i], oks[i] = checked_pose(rvec, tvec)
    dev, dt = x2d.device, x3d.dtype
    return PoseEstimate(torch.as_tensor(Rs, dtype=dt, device=dev), torch.as_tensor(ts, dtype=dt, device=dev), torch.as_tensor(oks, device=dev))


def reprojection_residual(x3d: torch.Tensor, x2d: torch.Tensor, est: PoseEstimate, K: torch.Tensor) -> torch.Tensor:
    """``(N,)`` pixels: the mean distance of the keypoints ``x2d (N, G, 2)`` (NaN rows left out)
    to the projections of ``x3d (N, G, 3)`` under the pose ``est`` solved from them; NaN where
    the solve failed. Small beside the keypoints' error to the GT: they agree on one wrong pose."""
    d = (project(transform(x3d, est.R.to(x3d.dtype), est.t.to(x3d.dtype)), K.to(x3d.dtype)) - x2d).norm(dim=-1).nanmean(-1)
    return torch.where(est.valid, d, torch.full_like(d, float("nan")))


def _keypoints_of(corr: Correspondences, extractor_name: str) -> torch.Tensor:
    """``(N, G, 3)``: the group's 3D point, checked to be the same for every hypothesis of a group."""
    kp = corr.x3d[:, :, 0]
    if not torch.allclose(corr.x3d, kp[:, :, None].expand_as(corr.x3d)):
        raise ValueError(f"extractor={extractor_name}: its hypotheses of a group have different 3D points (a dense extractor); "
                         "this benchmark is for keypoint extractors (dgecn, segdriven, pvnet)")
    return kp


def _summary(metric: PoseMetrics) -> dict:
    s = metric.compute()
    mean, per = s["mean"], s["per_object"]
    return {"ad_0.1d_rot": float(mean["ad_0.1d_rot"]), "re_median_deg": math.degrees(float(mean["re_median"])),
            "per_object": {str(o): {"ad_0.1d_rot": float(v["ad_0.1d_rot"]), "re_median_deg": math.degrees(float(v["re_median"]))}
                           for o, v in per.items()}}


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", required=True, help="a train.py run's checkpoint of an image extractor with keypoints")
    p.add_argument("--split", choices=("test", "val"), default="test", help="the split whose GT RoIs are read (default test)")
    p.add_argument("--batches", type=int, default=0, help="at most this many batches (default 0: the whole split)")
    p.add_argument("--jitter", type=int, default=0, help="read each RoI this many more times, jittered, and score the averaged readings (default 0)")
    p.add_argument("--jitter-amp", type=float, default=0.1, help="the jitter's largest shift and scale change, a fraction of the RoI side (default 0.1)")
    p.add_argument("--json", type=Path, help="write every figure here")
    p.add_argument("overrides", nargs="*", help="Hydra overrides as the run was trained, e.g. profile=cpu_long data.synth.test_scenes=10")
    a = p.parse_args(argv)
    if a.batches < 0:
        p.error("--batches must be >= 0")
    if a.jitter < 0:
        p.error("--jitter must be >= 0")
    if not 0.0 <= a.jitter_amp < 1.0:
        p.error("--jitter-amp must be in [0, 1)")
    overrides = ["model=dgecn", *a.overrides]
    if a.split == "val":  # the val split read as a test split, every instance a target
        overrides += ["data.test_split=val", "data.targets=null"]
    cfg = compose_train(overrides)
    dm, model = build_model(cfg, "test", a.ckpt)
    model.eval()
    ex, name = model.extractor, str(cfg.extractor._target_)
    methods = METHODS + (TTA_METHODS if a.jitter else ())
    metrics = {m: PoseMetrics(dm.objects, bop19=False) for m in methods}
    pixel_keys = ("top1", "centroid", "oracle", "spread", "centroid_residual") + (("tta_centroid", "jitter_spread") if a.jitter else ())
    pixels: dict[str, list[torch.Tensor]] = {k: [] for k in pixel_keys}
    generator = torch.Generator().manual_seed(0)
    obj_ids: list[torch.Tensor] = []
    M = 0
    with torch.no_grad():
        for i, batch in enumerate(dm.test_dataloader()):
            if a.batches and i >= a.batches:
                break
            out = ex(batch, ex.gt_rois(batch))
            corr = ex.correspondences(out, batch)
            kp = _keypoints_of(corr, name)
            gt = pose_targets(batch)  # one row per GT instance, as gt_rois' RoIs
            R_gt, t_gt, K = gt.R.to(kp.dtype), gt.t.to(kp.dtype), corr.K
            gt2d = project(transform(kp, R_gt, t_gt), K)
            points = keypoint_aggregates(corr.x2d, corr.weight, corr.valid, gt2d)
            est = {"head": model.head(corr)} | {m: solve_keypoints(kp, points[m], K) for m in METHODS[1:]}
            if a.jitter:  # the same image outputs, the RoIs read again jittered
                readings = [corr]
                for _ in range(a.jitter):
                    rois = jitter_rois(out["rois"], a.jitter_amp, generator)
                    readings.append(ex.correspondences({**out, "rois": rois, "roi": ex.forward_rois(batch, out["image"], rois)}, batch))
                cents = torch.stack([keypoint_aggregates(r.x2d, r.weight, r.valid, gt2d)["centroid"] for r in readings])
                points["tta_centroid"] = cents.nanmean(0)
                est["tta_centroid"] = solve_keypoints(kp, points["tta_centroid"], K)
                est["tta_head"] = model.head(pool_hypotheses(readings))
                pixels["tta_centroid"].append((points["tta_centroid"] - gt2d).norm(dim=-1).nanmean(-1))
                pixels["jitter_spread"].append(jitter_spread(cents))
            for m, e in est.items():
                metrics[m].update(corr.obj_id, e.R, e.t, R_gt, t_gt, K, e.valid)
            for k, v in keypoint_errors(corr.x2d, corr.weight, corr.valid, points).items():
                pixels[k].append(v)
            pixels["centroid_residual"].append(reprojection_residual(kp, points["centroid"], est["centroid"], K))
            obj_ids.append(corr.obj_id)
            M = corr.x2d.shape[2]
    if not obj_ids:
        raise ValueError(f"the {a.split} split gave no batch")
    obj = torch.cat(obj_ids)
    px = {k: torch.cat(v) for k, v in pixels.items()}
    pix = lambda sel: {k: float(v[sel].nanmean()) for k, v in px.items()}  # noqa: E731
    result = {
        "checkpoint": a.ckpt, "split": a.split, "instances": int(obj.numel()), "hypotheses_per_keypoint": M, "overrides": list(a.overrides),
        "without_hypotheses": int(torch.isnan(px["top1"]).sum()),
        "jitter": {"readings": a.jitter, "amp": a.jitter_amp},
        "rotation": {m: _summary(metrics[m]) for m in methods},
        "pixels": {"all": pix(torch.ones_like(obj, dtype=torch.bool)), "per_object": {str(o): pix(obj == o) for o in obj.unique().tolist()}},
    }
    names = {o: getattr(dm.objects[o], "name", str(o)) or str(o) for o in dm.objects}
    print(f"{a.ckpt}: {result['instances']} {a.split} instances (GT RoIs), {M} hypotheses per keypoint; "
          f"{result['without_hypotheses']} without any (failures for every method but gt, left out of the pixel errors)")
    print("rotation alone, ADD(-S)@0.1d % (median error, deg):")
    cols = ["mean", *[str(o) for o in sorted(dm.objects)]]
    print(f"{'':10s}" + "".join(f"{(c if c == 'mean' else names[int(c)]):>16s}" for c in cols))
    for m in methods:
        r = result["rotation"][m]
        cells = [(r["ad_0.1d_rot"], r["re_median_deg"])] + [(r["per_object"][c]["ad_0.1d_rot"], r["per_object"][c]["re_median_deg"])
                                                            if c in r["per_object"] else (float("nan"), float("nan")) for c in cols[1:]]
        print(f"{m:10s}" + "".join(f"{x:8.1f} ({y:5.1f})" for x, y in cells))
    print(f"keypoint image error, px (mean): top1 / centroid / oracle / cloud spread (spread / sqrt({M}): the centroid's noise) / "
          "the centroids' residual to the pose solved from them")
    if a.jitter:
        print(f"  ... then, over the RoI and {a.jitter} jittered readings (up to {a.jitter_amp:g} of its side): the averaged centroid's "
              "error / the centroids' spread over the readings")
    for key, v in [("all", result["pixels"]["all"]), *[(names[int(o)], d) for o, d in result["pixels"]["per_object"].items()]]:
        line = f"  {key:10s} {v['top1']:6.1f} {v['centroid']:6.1f} {v['oracle']:6.1f} {v['spread']:6.1f} {v['centroid_residual']:6.1f}"
        print(line + (f"   {v['tta_centroid']:6.1f} {v['jitter_spread']:6.1f}" if a.jitter else ""))
    write_json(a.json, result)
    return result


if __name__ == "__main__":
    configure_program()
    main()
