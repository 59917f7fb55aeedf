"""Pose error functions (BOP toolkit ``pose_error.py`` definitions) and recall/AUC summaries.

Errors are in metres (``add``, ``adi``) or pixels (``proj``); all are batched over leading
dimensions. A failed estimate is represented by an infinite error.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch

from ..geometry import perspective_divide, project, transform

__all__ = [
    "add",
    "adi",
    "PointIndex",
    "proj",
    "proj_sym",
    "min_over_symmetries",
    "auc_vocap",
    "auc_thresholds",
    "summarize_pose_errors",
    "RECALL_KEYS",
    "rotation_error",
    "add_median_errors",
    "MEDIAN_KEYS",
    "PART_KEYS",
    "add_part_recalls",
]


def add(R_pred: torch.Tensor, t_pred: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """ADD: mean distance between model points under the two poses.

    Args:
        R_pred, R_gt: ``(*, 3, 3)``.
        t_pred, t_gt: ``(*, 3)`` metres.
        points: ``(N, 3)`` or ``(*, N, 3)`` model points, metres.

    Returns:
        ``(*,)`` metres.
    """
    return (transform(points, R_pred, t_pred) - transform(points, R_gt, t_gt)).norm(dim=-1).mean(-1)


class PointIndex:
    """A KD-tree (``scipy.spatial.cKDTree``) on one object's model points, built once and
    reused for every ADD-S of that object (the BOP toolkit builds one per estimate).

    ``points``: ``(N, 3)`` metres. The tree is float64 on the CPU whatever the tensor's device.
    """

    def __init__(self, points: torch.Tensor) -> None:
        from scipy.spatial import cKDTree

        self.points = points
        self.tree = cKDTree(points.detach().double().cpu().numpy())

    def nearest(self, queries: torch.Tensor) -> torch.Tensor:
        """``(..., 3)`` metres -> ``(...,)`` distance to the nearest model point, float64."""
        q = queries.detach().double().cpu().numpy().reshape(-1, 3)
        d, _ = self.tree.query(q, k=1)
        return torch.as_tensor(d, dtype=torch.float64).reshape(queries.shape[:-1]).to(queries.device)


def adi(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    max_elements: int = 1 << 24,
    index: PointIndex | None = None,
) -> torch.Tensor:
    """ADI / ADD-S: mean over GT-posed points of the distance to the nearest predicted-posed point.

    Two paths with the same values (to rounding, < 1e-12 m):

    * ``index`` given (a ``PointIndex`` of ``points``, the evaluation path): the GT-posed points
      are mapped into the predicted pose's model frame, ``R_pred^T (R_gt p + t_gt - t_pred)``
      (distances are rigid-invariant), and their nearest model points are found in the
      object's KD-tree: ``O(N log N)`` per instance instead of ``O(N^2)``.
    * otherwise brute-force distances in chunks of GT points, at most ``max_elements`` held at
      once: the device-friendly path for training-time metrics on small point sets.

    Args:
        points: ``(N, 3)`` model points (``(*, N, 3)`` only without ``index``), metres.

    Returns:
        ``(*,)`` metres.
    """
    if index is not None:
        p_gt = transform(points, R_gt, t_gt)  # (*, N, 3)
        q = ((p_gt - t_pred[..., None, :]) @ R_pred)  # R_pred^T (p - t_pred), as row vectors
        return index.nearest(q).mean(-1).to(p_gt.dtype)
    p_pred = transform(points, R_pred, t_pred)  # (*, N, 3)
    p_gt = transform(points, R_gt, t_gt)
    batch = p_gt.shape[:-2]
    n = p_gt.shape[-2]
    p_pred = p_pred.reshape(-1, n, 3)
    p_gt = p_gt.reshape(-1, n, 3)
    chunk = max(1, max_elements // max(1, p_gt.shape[0] * n))
    mins = []
    for s in range(0, n, chunk):
        d = torch.cdist(p_gt[:, s : s + chunk], p_pred, compute_mode="donot_use_mm_for_euclid_dist")
        mins.append(d.min(dim=-1).values)
    return torch.cat(mins, dim=-1).mean(-1).reshape(batch)


def proj(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
) -> torch.Tensor:
    """REP / 2D projection error: mean pixel distance between the projected model points.

    Args:
        K: ``(*, 3, 3)`` intrinsics.

    Returns:
        ``(*,)`` pixels.
    """
    uv_pred = project(transform(points, R_pred, t_pred), K)
    uv_gt = project(transform(points, R_gt, t_gt), K)
    return (uv_pred - uv_gt).norm(dim=-1).mean(-1)


def proj_sym(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    sym_R: torch.Tensor,
    sym_t: torch.Tensor,
    max_elements: int = 1 << 24,
) -> torch.Tensor:
    """Symmetric REP: minimum of ``proj`` over the GT poses made equivalent by the symmetries.

    Computed in chunks of instances so that at most about ``max_elements`` projected points
    are held at once (continuous symmetries give hundreds of GT poses).

    Args:
        R_pred, t_pred, R_gt, t_gt, K: as in ``proj``, with leading dims ``(B,)``.
        points: ``(N, 3)``.
        sym_R: ``(S, 3, 3)``; sym_t: ``(S, 3)`` metres (identity included).

    Returns:
        ``(B,)`` pixels.
    """
    return min_over_symmetries(R_pred, t_pred, R_gt, t_gt, points, sym_R, sym_t, K=K, reduce="mean", max_elements=max_elements)


def rotation_error(R_pred: torch.Tensor, R_gt: torch.Tensor, sym_R: torch.Tensor | None = None) -> torch.Tensor:
    """BOP's rotation error ``arccos((tr(R_pred^T R_gt) - 1) / 2)``, for a symmetric object the
    smallest over its symmetries (to ``R_gt S`` for each ``S``; for a sampled continuous
    symmetry this leaves the tilt of the axis).

    Args:
        R_pred, R_gt: ``(B, 3, 3)``; sym_R: ``(S, 3, 3)`` (identity included) or ``None``.

    Returns:
        ``(B,)`` radians in ``[0, pi]``.
    """
    R_ref = R_gt[:, None] if sym_R is None else R_gt[:, None] @ sym_R[None]  # (B, S, 3, 3)
    cos = ((R_pred[:, None] * R_ref).sum((-2, -1)) - 1.0) / 2.0  # tr(R_pred^T R_ref) = sum of the elementwise product
    return torch.arccos(cos.clamp(-1.0, 1.0)).amin(-1)


def min_over_symmetries(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    sym_R: torch.Tensor,
    sym_t: torch.Tensor,
    K: torch.Tensor | None = None,
    reduce: str = "mean",
    max_elements: int = 1 << 24,
) -> torch.Tensor:
    """``min_S reduce_x |f(P_est x) - f(P_gt S x)|`` over the symmetries ``S``: the shared core
    of the symmetric REP (``K``, mean), MSPD (``K``, max) and MSSD (no ``K``, max).

    ``f`` projects with ``K (B, 3, 3)`` when given (pixels), else is the identity (metres).
    Computed in chunks of instances so that at most about ``max_elements`` points are held at
    once (continuous symmetries give hundreds of GT poses).

    Args:
        R_pred, t_pred, R_gt, t_gt: ``(B, 3, 3)``, ``(B, 3)`` metres; points: ``(N, 3)``;
        sym_R: ``(S, 3, 3)``, sym_t: ``(S, 3)`` metres (identity included); reduce: ``mean`` | ``max``.

    Returns:
        ``(B,)``.
    """
    if reduce not in ("mean", "max"):
        raise ValueError(f"reduce must be 'mean' or 'max', got {reduce!r}")
    S, N = sym_R.shape[0], points.shape[0]
    p_pred = transform(points, R_pred, t_pred)  # (B, N, 3), the same for every symmetry
    if K is not None:
        p_pred = project(p_pred, K)
    sym_points = points @ sym_R.transpose(1, 2) + sym_t[:, None]  # (S, N, 3): S_R p + S_t
    chunk = max(1, max_elements // max(1, S * N))
    out = []
    for s in range(0, R_gt.shape[0], chunk):
        sl = slice(s, s + chunk)
        if K is None:
            p_gt = torch.einsum("bij,snj->bsni", R_gt[sl], sym_points) + t_gt[sl, None, None]  # (b, S, N, 3)
        else:  # K (R S p + t) = (K R) S p + K t: one product per point, not two (0.6x the time)
            KR, Kt = K[sl] @ R_gt[sl], (K[sl] @ t_gt[sl, :, None])[..., 0]
            p_gt = perspective_divide(torch.einsum("bij,snj->bsni", KR, sym_points) + Kt[:, None, None])  # (b, S, N, 2)
        d = (p_pred[sl, None] - p_gt).norm(dim=-1)  # (b, S, N)
        e = d.mean(-1) if reduce == "mean" else d.amax(-1)
        out.append(e.min(dim=-1).values)
    return torch.cat(out) if out else R_gt.new_zeros(0)


def auc_vocap(errors: torch.Tensor, max_threshold: float = 0.1) -> float:
    """Area under the accuracy-threshold curve up to ``max_threshold``, normalised to [0, 1].

    Exactly the YCB-Video toolbox's ``VOCap`` as used for the ADD(-S) AUC: errors above the
    threshold (and non-finite ones) count as failures, the curve is the fraction of instances
    with error <= d, integrated as a step function from 0 to ``max_threshold``.

    Args:
        errors: ``(N,)`` (metres for ADD/ADD-S); ``N = 0`` gives 0.
    """
    d = errors.detach().double().flatten().cpu()
    n = d.numel()
    if n == 0:
        return 0.0
    d = torch.where(torch.isnan(d) | (d > max_threshold), torch.full_like(d, float("inf")), d)
    d, _ = torch.sort(d)
    acc = torch.arange(1, n + 1, dtype=torch.float64) / n
    finite = torch.isfinite(d)
    rec, prec = d[finite], acc[finite]
    if rec.numel() == 0:
        return 0.0
    mrec = torch.cat((torch.zeros(1, dtype=torch.float64), rec, torch.tensor([max_threshold], dtype=torch.float64)))
    mpre = torch.cat((torch.zeros(1, dtype=torch.float64), prec, prec[-1:]))
    mpre = torch.cummax(mpre, dim=0).values
    i = torch.nonzero(mrec[1:] != mrec[:-1]).flatten() + 1
    return float(((mrec[i] - mrec[i - 1]) * mpre[i]).sum() / max_threshold)


def auc_thresholds(errors: torch.Tensor, thresholds: Sequence[float] | torch.Tensor) -> float:
    """Mean recall over a list of thresholds (GDR-Net's AUC, e.g. 1..10 cm): in [0, 1].

    Recall at ``th`` is the fraction of ``errors`` strictly below ``th``; non-finite errors fail.
    """
    e = errors.detach().double().flatten().cpu()
    th = torch.as_tensor(thresholds, dtype=torch.float64).flatten()
    if e.numel() == 0 or th.numel() == 0:
        return 0.0
    e = torch.nan_to_num(e, nan=float("inf"))
    return float((e[None, :] < th[:, None]).double().mean())


#: ``add_median_errors``' keys: rotation error (radians), translation error and its depth part (metres)
MEDIAN_KEYS = ("re_median", "te_median", "tz_median")

RECALL_KEYS = ("ad_0.02d", "ad_0.05d", "ad_0.1d", "rep_5px", "auc_adds", "auc_ad", "n")


def summarize_pose_errors(
    obj_ids: torch.Tensor,
    err_ad: torch.Tensor,
    err_adi: torch.Tensor,
    err_rep: torch.Tensor,
    diameters: Mapping[int, float],
    auc_max_threshold: float = 0.1,
) -> dict:
    """Per-object recalls and their mean over objects (as papers report them).

    Args:
        obj_ids: ``(N,)`` BOP object ids.
        err_ad: ``(N,)`` ADD(-S) in metres (ADD-S for symmetric objects), ``inf`` = failure.
        err_adi: ``(N,)`` ADD-S in metres.
        err_rep: ``(N,)`` REP in pixels (symmetric REP for symmetric objects).
        diameters: ``obj_id -> diameter`` in metres.

    Returns:
        ``{"per_object": {"<obj_id>": {key: value}}, "mean": {key: value}}`` with the keys
        ``RECALL_KEYS``: recalls and AUCs in percent, ``n`` the number of GT instances. Objects
        with no instance are omitted.
    """
    per_object: dict[str, dict[str, float]] = {}
    ids = obj_ids.detach().long().cpu()
    ad, ai, rep = (torch.nan_to_num(x.detach().double().cpu(), nan=float("inf")) for x in (err_ad, err_adi, err_rep))
    for oid in sorted(set(ids.tolist())):
        if oid not in diameters:
            raise KeyError(f"object id {oid} has no diameter (known objects: {sorted(diameters)})")
        m = ids == oid
        diam = float(diameters[oid])
        per_object[str(oid)] = {
            "ad_0.02d": 100.0 * float((ad[m] < 0.02 * diam).double().mean()),
            "ad_0.05d": 100.0 * float((ad[m] < 0.05 * diam).double().mean()),
            "ad_0.1d": 100.0 * float((ad[m] < 0.1 * diam).double().mean()),
            "rep_5px": 100.0 * float((rep[m] < 5.0).double().mean()),
            "auc_adds": 100.0 * auc_vocap(ai[m], auc_max_threshold),
            "auc_ad": 100.0 * auc_vocap(ad[m], auc_max_threshold),
            "n": int(m.sum()),
        }
    mean: dict[str, float] = {}
    if per_object:
        for k in RECALL_KEYS:
            vals = [v[k] for v in per_object.values()]
            mean[k] = int(sum(vals)) if k == "n" else sum(vals) / len(vals)
    return {"per_object": per_object, "mean": mean}


#: ADD(-S)@0.1d of each half of the pose alone: ``ad_0.1d_rot`` scores the estimated rotation
#: with the GT translation, ``ad_0.1d_trans`` the estimated translation with the GT rotation
PART_KEYS = ("ad_0.1d_rot", "ad_0.1d_trans")


def add_part_recalls(summary: dict, obj_ids: torch.Tensor, errors: Mapping[str, torch.Tensor], diameters: Mapping[int, float]) -> None:
    """Add the recalls at 0.1 d of the errors in ``errors`` (``PART_KEYS`` -> ``(N,)`` ADD(-S) in
    metres of a pose with one half replaced by the GT, ``inf`` = no estimate) to ``summary``'s
    objects and, as the mean over objects (as ``ad_0.1d``), to its ``mean``.

    They split ``ad_0.1d`` into what the rotation and the translation each allow: a method
    whose ``ad_0.1d_trans`` is low fails on its translation (usually its depth) whatever its
    rotation, one whose ``ad_0.1d_rot`` is low on its rotation. Both are upper bounds of
    ``ad_0.1d`` only roughly (an error of one half can partly cancel one of the other).
    """
    ids = obj_ids.detach().long().cpu()
    for key, e in errors.items():
        e = torch.nan_to_num(e.detach().double().cpu(), nan=float("inf"))
        for oid, row in summary["per_object"].items():
            m = ids == int(oid)
            row[key] = 100.0 * float((e[m] < 0.1 * float(diameters[int(oid)])).double().mean())
        if summary["mean"]:
            summary["mean"][key] = sum(r[key] for r in summary["per_object"].values()) / len(summary["per_object"])


def add_median_errors(summary: dict, obj_ids: torch.Tensor, errors: Mapping[str, torch.Tensor]) -> None:
    """Add the median of each error in ``errors`` (``MEDIAN_KEYS`` -> ``(N,)``, ``inf`` or NaN =
    no estimate) to ``summary``'s objects and, pooled over all instances, to its ``mean``
    (NaN where no estimate exists). The medians (the mean of the two middle values for an even
    count) are over the instances with an estimate;
    ``n_invalid`` counts the others. They tell what a recall cannot: whether the rotation or
    the translation (and its depth) is what is off."""
    ids = obj_ids.detach().long().cpu()
    for key, e in errors.items():
        e = e.detach().double().cpu()
        ok = torch.isfinite(e)
        for oid, row in summary["per_object"].items():
            m = ok & (ids == int(oid))
            row[key] = float(e[m].quantile(0.5)) if m.any() else float("nan")
        if summary["mean"]:
            summary["mean"][key] = float(e[ok].quantile(0.5)) if ok.any() else float("nan")
