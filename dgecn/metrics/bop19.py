"""The BOP 2019 challenge's pose errors and average recalls (Hodan et al., BOP toolkit
``pose_error.py``, ``pose_matching.py``, ``eval_calc_scores.py``; written from their definitions).

* MSSD (maximum symmetry-aware surface distance, metres):
  ``min_S max_x |P_est x - P_gt S x|`` over the object's symmetries ``S`` (identity included;
  discrete + sampled continuous ones from ``models_info.json``).
* MSPD (maximum symmetry-aware projection distance, pixels): the same with both point sets
  projected by ``K``.
* Correctness thresholds: MSSD ``0.05, 0.10, ..., 0.50 x`` the object diameter; MSPD
  ``5, 10, ..., 50 x (image width / 640)`` pixels.
* Matching (``match_counts``), per image and object and separately for every threshold: the
  estimates, in decreasing score (only the top ``inst_count``), are matched greedily to the
  not yet matched GT instance with the smallest error below the threshold. The recall at a
  threshold is the matched GT instances over the targets; a missing estimate is a failure.
  AR is the mean recall over the thresholds. BOP's dataset score pools the targets of all
  objects (``ar_pooled``); the per-object ARs are reported beside it.

VSD (``vsd.py``) needs the object rendered at each pose and the split's depth images: the BOP
evaluator (``datamodules/evaluate_bop.py``) computes AR_VSD where a split has them; the
training-time ``PoseMetrics`` report AR_MSSD and AR_MSPD.
"""

from __future__ import annotations

import numpy as np
import torch

from .functional import min_over_symmetries

__all__ = ["MSSD_FRACTIONS", "MSPD_PIXELS", "match_counts", "mspd", "mspd_thresholds", "mssd", "mssd_thresholds", "recall_at"]

MSSD_FRACTIONS = tuple(np.arange(0.05, 0.51, 0.05).round(2).tolist())
MSPD_PIXELS = tuple(range(5, 51, 5))


def mssd_thresholds(diameter: float) -> np.ndarray:
    """``(10,)`` metres."""
    return np.asarray(MSSD_FRACTIONS) * diameter


def mspd_thresholds(image_width: float) -> np.ndarray:
    """``(10,)`` pixels (BOP scales them by ``image width / 640``)."""
    return np.asarray(MSPD_PIXELS, dtype=np.float64) * (image_width / 640.0)


def mssd(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    sym_R: torch.Tensor,
    sym_t: torch.Tensor,
    max_elements: int = 1 << 23,
) -> torch.Tensor:
    """MSSD.

    Args:
        R_pred, R_gt: ``(B, 3, 3)``; t_pred, t_gt: ``(B, 3)`` metres; points: ``(N, 3)`` metres;
        sym_R: ``(S, 3, 3)``, sym_t: ``(S, 3)`` metres, the identity included.

    Returns:
        ``(B,)`` metres.
    """
    return min_over_symmetries(R_pred, t_pred, R_gt, t_gt, points, sym_R, sym_t, reduce="max", max_elements=max_elements)


def mspd(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    sym_R: torch.Tensor,
    sym_t: torch.Tensor,
    max_elements: int = 1 << 23,
) -> torch.Tensor:
    """MSPD; ``K (B, 3, 3)``, the rest as ``mssd``. Returns ``(B,)`` pixels."""
    return min_over_symmetries(R_pred, t_pred, R_gt, t_gt, points, sym_R, sym_t, K=K, reduce="max", max_elements=max_elements)


def match_counts(errors: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """Greedy BOP matching of one image's estimates of one object, for every threshold.

    Args:
        errors: ``(E, G)`` errors of the estimates (rows, in decreasing score, already cut to
            the top ``inst_count``) against the GT instances (columns).
        thresholds: ``(T,)``.

    Returns:
        ``(T,)`` int, the GT instances matched at each threshold.
    """
    E, G = errors.shape
    out = np.zeros(len(thresholds), dtype=np.int64)
    for k, th in enumerate(thresholds):
        matched = np.zeros(G, dtype=bool)
        for e in range(E):
            cand = np.where(~matched & (errors[e] < th), errors[e], np.inf)
            g = int(np.argmin(cand)) if G else -1
            if G and np.isfinite(cand[g]):
                matched[g] = True
        out[k] = int(matched.sum())
    return out


def recall_at(errors: torch.Tensor, thresholds: np.ndarray) -> np.ndarray:
    """``(T,)`` fraction of the one-to-one matched ``errors (N,)`` below each threshold (a
    non-finite error fails): the recalls when every estimate has its own GT instance."""
    e = torch.nan_to_num(errors.detach().double().cpu(), nan=float("inf")).numpy()
    if e.size == 0:
        return np.zeros(len(thresholds))
    return (e[None, :] < np.asarray(thresholds)[:, None]).mean(1)
