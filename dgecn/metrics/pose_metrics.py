"""``PoseMetrics``: a torchmetrics ``Metric`` accumulating per-instance pose errors."""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial

import torch
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from ..objects import ObjectModel
from .bop19 import mspd, mspd_thresholds, mssd, mssd_thresholds, recall_at
from .functional import PointIndex, add, add_median_errors, add_part_recalls, adi, proj, proj_sym, rotation_error, summarize_pose_errors

__all__ = ["PoseMetrics"]


class PoseMetrics(Metric):
    """Accumulates ADD, ADD-S, ADD(-S), REP, MSSD, MSPD and the rotation / translation errors
    per GT instance, with the object id.

    ``update`` takes one row per ground-truth instance; a GT instance with no prediction is
    passed with ``valid=False`` and counts as a failure (infinite errors). States are
    concatenated across processes (``dist_reduce_fx="cat"``), so ``compute`` gives the same
    result under DDP as on one process.

    ``compute`` returns ``summarize_pose_errors``'s dict (recalls in percent, per object and the
    mean over objects) plus ``"add_mean"``: the mean plain ADD in metres over valid estimates,
    and ``"n_invalid"``. With ``bop19=True`` (the default) the BOP 2019 average recalls are
    added in percent (``bop19.py``): ``ar_mssd``, ``ar_mspd`` and their mean ``ar`` per object;
    in ``mean`` they pool the instances of all objects, as BOP scores a dataset. The medians of
    the rotation error (``re_median``, radians, over the object's symmetries), the translation
    error (``te_median``, metres) and its depth part (``tz_median``) over the instances with an
    estimate are added likewise (``add_median_errors``; pooled in ``mean``), and so are
    ``ad_0.1d_rot`` / ``ad_0.1d_trans``, ADD(-S)@0.1d of the estimated rotation with the GT
    translation and of the estimated translation with the GT rotation (``add_part_recalls``:
    which half of the pose keeps the recall down). Each row is its
    own match here (one estimate per GT instance); ``evaluate_bop`` does BOP's greedy matching.

    Args:
        objects: ``obj_id -> ObjectModel`` (their symmetries are used by MSSD/MSPD).
        auc_max_threshold: metres, the ADD(-S) AUC's upper bound.
        image_width: pixels, scales the MSPD thresholds (BOP: ``5..50 x width / 640``).
        bop19: compute MSSD/MSPD (their cost grows with the continuous symmetries' samples).
    """

    full_state_update = False
    #: the per-instance states (``errors()``' keys)
    STATES = ("obj_id", "err_add", "err_adi", "err_ad", "err_rep", "err_mssd", "err_mspd", "err_re", "err_te", "err_tz", "err_ad_rot", "err_ad_trans")

    def __init__(
        self, objects: Mapping[int, ObjectModel], auc_max_threshold: float = 0.1, image_width: float = 640.0, bop19: bool = True, **kwargs
    ) -> None:
        super().__init__(**kwargs)
        if not objects:
            raise ValueError("PoseMetrics needs at least one object")
        self.objects = dict(objects)
        self.auc_max_threshold = auc_max_threshold
        self._indices: dict[int, PointIndex] = {}
        self.image_width, self.bop19 = float(image_width), bop19
        for name in self.STATES:
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(
        self,
        obj_id: torch.Tensor,
        R_pred: torch.Tensor,
        t_pred: torch.Tensor,
        R_gt: torch.Tensor,
        t_gt: torch.Tensor,
        K: torch.Tensor,
        valid: torch.Tensor | None = None,
    ) -> None:
        """Args: ``obj_id (B,)``, ``R_* (B,3,3)``, ``t_* (B,3)`` metres, ``K (B,3,3)``, ``valid (B,)``."""
        B = obj_id.shape[0]
        if valid is None:
            valid = torch.ones(B, dtype=torch.bool, device=obj_id.device)
        e_add = torch.full((B,), float("inf"), dtype=torch.float64, device=obj_id.device)
        e_adi, e_ad, e_rep, e_mssd, e_mspd, e_re, e_te, e_tz, e_rot, e_trans = (e_add.clone() for _ in range(10))
        for oid in obj_id.unique().tolist():
            if oid not in self.objects:
                raise KeyError(f"PoseMetrics: object id {oid} is not among the known objects {sorted(self.objects)}")
            o = self.objects[oid]
            m = (obj_id == oid) & valid.bool() & torch.isfinite(R_pred).flatten(1).all(1) & torch.isfinite(t_pred).all(1)
            if not m.any():
                continue
            pts = o.points.to(R_pred.device, torch.float64)
            args = [x[m].double() for x in (R_pred, t_pred, R_gt, t_gt)]
            e_add[m] = add(*args, pts)
            e_adi[m] = adi(*args, pts, index=self.point_index(oid) if pts.device.type == "cpu" else None)
            e_ad[m] = e_adi[m] if o.symmetric else e_add[m]
            ad = partial(adi, index=self.point_index(oid) if pts.device.type == "cpu" else None) if o.symmetric else add
            e_rot[m] = ad(args[0], args[3], args[2], args[3], pts)  # the estimated R, the GT t
            e_trans[m] = ad(args[2], args[1], args[2], args[3], pts)  # the GT R, the estimated t
            e_re[m] = rotation_error(args[0], args[2], o.sym_R.to(pts) if o.symmetric else None)
            e_te[m] = (args[1] - args[3]).norm(dim=-1)
            e_tz[m] = (args[1][:, 2] - args[3][:, 2]).abs()
            if o.symmetric:
                e_rep[m] = proj_sym(*args, K[m].double(), pts, o.sym_R.to(pts), o.sym_t.to(pts))
            else:
                e_rep[m] = proj(*args, K[m].double(), pts)
            if self.bop19:
                sym = (o.sym_R.to(pts), o.sym_t.to(pts))
                e_mssd[m] = mssd(*args, pts, *sym)
                e_mspd[m] = mspd(*args, K[m].double(), pts, *sym)
        self.obj_id.append(obj_id.long())
        self.err_add.append(e_add)
        self.err_adi.append(e_adi)
        self.err_ad.append(e_ad)
        self.err_rep.append(e_rep)
        self.err_mssd.append(e_mssd)
        self.err_mspd.append(e_mspd)
        self.err_re.append(e_re)
        self.err_te.append(e_te)
        self.err_tz.append(e_tz)
        self.err_ad_rot.append(e_rot)
        self.err_ad_trans.append(e_trans)

    def point_index(self, obj_id: int) -> PointIndex:
        """The KD-tree of an object's model points (built on first use, then reused)."""
        if obj_id not in self._indices:
            self._indices[obj_id] = PointIndex(self.objects[obj_id].points.double())
        return self._indices[obj_id]

    def errors(self) -> dict[str, torch.Tensor]:
        """The accumulated per-instance errors, concatenated (synced under DDP in ``compute``)."""
        out = {}
        for k in self.STATES:
            state = getattr(self, k)  # a list before sync, one tensor after it
            if isinstance(state, list):
                state = dim_zero_cat(state) if state else torch.empty(0, dtype=torch.long if k == "obj_id" else torch.float64)
            out[k] = state
        return out

    def compute(self) -> dict:
        return self.summarize(self.errors())

    def summarize(self, e: dict[str, torch.Tensor]) -> dict:
        """``compute``'s summary of per-instance errors given as ``errors()`` returns them (e.g.
        gathered from worker processes by ``evaluate_bop``)."""
        out = summarize_pose_errors(
            e["obj_id"],
            e["err_ad"],
            e["err_adi"],
            e["err_rep"],
            {k: o.diameter for k, o in self.objects.items()},
            self.auc_max_threshold,
        )
        if self.bop19:
            add_average_recalls(out, e["obj_id"], e["err_mssd"], e["err_mspd"], self.objects, self.image_width)
        add_median_errors(out, e["obj_id"], {"re_median": e["err_re"], "te_median": e["err_te"], "tz_median": e["err_tz"]})
        diameters = {k: o.diameter for k, o in self.objects.items()}
        add_part_recalls(out, e["obj_id"], {"ad_0.1d_rot": e["err_ad_rot"], "ad_0.1d_trans": e["err_ad_trans"]}, diameters)
        finite = torch.isfinite(e["err_add"])
        out["add_mean"] = float(e["err_add"][finite].mean()) if finite.any() else float("nan")
        out["n_invalid"] = int((~finite).sum())
        return out


def add_average_recalls(
    summary: dict, obj_id: torch.Tensor, err_mssd: torch.Tensor, err_mspd: torch.Tensor, objects: Mapping[int, ObjectModel], image_width: float
) -> None:
    """Add ``ar_mssd``, ``ar_mspd``, ``ar`` (percent) to ``summary``'s objects and its pooled mean."""
    ids = obj_id.detach().long().cpu()
    hits_mssd, hits_mspd, n = 0.0, 0.0, 0
    th_mspd = mspd_thresholds(image_width)
    for key, row in summary["per_object"].items():
        m = ids == int(key)
        r_mssd = recall_at(err_mssd[m], mssd_thresholds(objects[int(key)].diameter))
        r_mspd = recall_at(err_mspd[m], th_mspd)
        row["ar_mssd"], row["ar_mspd"] = 100.0 * float(r_mssd.mean()), 100.0 * float(r_mspd.mean())
        row["ar"] = (row["ar_mssd"] + row["ar_mspd"]) / 2
        k = int(m.sum())
        hits_mssd, hits_mspd, n = hits_mssd + row["ar_mssd"] * k, hits_mspd + row["ar_mspd"] * k, n + k
    if n:
        summary["mean"]["ar_mssd"], summary["mean"]["ar_mspd"] = hits_mssd / n, hits_mspd / n
        summary["mean"]["ar"] = (summary["mean"]["ar_mssd"] + summary["mean"]["ar_mspd"]) / 2
