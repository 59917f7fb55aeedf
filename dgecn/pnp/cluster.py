"""``ClusterPnP``: the learned heads' front end and decoding with nothing learned.

Mean-shift centre per keypoint cluster (``clusters.py``), the weak-perspective rotation fitted
to the centres (``decode.affine_rotation``), the translation in closed form given it, and with
``refine=gn`` Levenberg-Marquardt on the centres (``refine.py``). It is the non-learned
reference of the learned heads (a learned head starts from exactly this pose and learns a
correction) and a fast solver in its own right; it is differentiable in the hypotheses.
"""

from __future__ import annotations

import torch

from ..extractors.base import Correspondences
from .clusters import ClusterFrame
from .learned import LearnedPnPHead

__all__ = ["ClusterPnP"]


class ClusterPnP(LearnedPnPHead):
    """Robust centres + weak-perspective rotation + least-squares translation (+ LM).

    Args: ``LearnedPnPHead``'s (``rot_init`` must be ``affine``: without a network there is no
    other rotation; ``refine`` applies in training too, as nothing is trained).
    """

    def __init__(self, **learned) -> None:
        super().__init__(**learned)
        if self.rot_init != "affine":
            raise ValueError(f"ClusterPnP has no network: pnp.rot_init must be 'affine', got {self.rot_init!r}")
        if self.translation in ("site", "depth"):
            raise ValueError(
                f"ClusterPnP has no network to regress {'SITE' if self.translation == 'site' else 'the depth offset'}: "
                "pnp.translation must be 'lsq' or 'cluster'"
            )
        self.training = False  # no weights: the refinement always applies

    def regress(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        return frame.uv.new_zeros(corr.num_instances, 9)

    def train(self, mode: bool = True) -> "ClusterPnP":
        super().train(mode)
        self.training = False  # no weights: the test-time refinement always applies
        return self
