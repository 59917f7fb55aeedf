"""``extractor=segdriven``: Segmentation-driven 6D pose (Hu, Hugonot, Fua, Salzmann, CVPR 2019).

What is SegDriven's (read from the paper and ``cvlab-epfl/segmentation-driven-pose``; our
code): every cell of the object's segmentation predicts, per keypoint, a 2D offset to the
keypoint's projection and a confidence whose target is ``exp(-|offset error|)``; no depth. The
original's keypoints are the 8 corners of the object's 3D bounding box (``keypoints=bbox``; the
centre is added as the 9th group so every head sees the same group count as for the FPS
keypoints, ``keypoints=fps``).

The network, losses (L_s focal with ``seg_gamma``, L_k + the confidence term) and the top-M
hypotheses are DGECN's correspondence stage without its depth (``DGECNExtractor`` with
``use_depth=false``): DGECN builds on SegDriven, so this is the same code with SegDriven's
keypoints.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from ..objects import ObjectModel
from .dgecn import DGECNExtractor

__all__ = ["SegDrivenExtractor", "bbox_keypoints"]

KEYPOINTS = ("bbox", "fps")


def bbox_keypoints(points: torch.Tensor) -> torch.Tensor:
    """``(9, 3)``: the 8 corners of the axis-aligned bounding box of ``points (P, 3)`` (model
    frame, metres; x fastest: (min,min,min), (max,min,min), ...) and its centre."""
    lo, hi = points.min(0).values, points.max(0).values
    corners = [torch.stack([(hi if (i >> k) & 1 else lo)[k] for k in range(3)]) for i in range(8)]
    return torch.stack(corners + [(lo + hi) / 2])


class SegDrivenExtractor(DGECNExtractor):
    """SegDriven: per-cell offsets + confidences to the keypoints, no depth.

    Args:
        objects: ``obj_id -> ObjectModel``.
        keypoints: ``bbox`` (the 8 box corners + the centre, the original's) or ``fps`` (the
            objects' FPS keypoints + centre, as DGECN).
        **kwargs: ``DGECNExtractor`` arguments; ``use_depth`` must stay false.
    """

    supports_roi_depth = False  # no depth: extractor.roi_depth stays drn
    supports_keypoint_heatmap = False  # SegDriven's votes are offsets: extractor.keypoint_head stays offset

    def __init__(self, objects: Mapping[int, ObjectModel], keypoints: str = "bbox", **kwargs) -> None:
        if keypoints not in KEYPOINTS:
            raise ValueError(f"extractor.keypoints must be one of {list(KEYPOINTS)}, got {keypoints!r}")
        if kwargs.get("use_depth", False):
            raise ValueError("extractor=segdriven has no depth: extractor.use_depth must be false (extractor=dgecn adds depth)")
        kwargs["use_depth"] = False
        super().__init__(objects, **kwargs)
        self.keypoint_kind = keypoints
        if keypoints == "bbox":
            if self.num_groups != 9:
                raise ValueError(f"extractor.keypoints=bbox gives 9 groups (8 corners + the centre); extractor.num_groups is {self.num_groups}")
            ids = self.obj_ids.tolist()
            self.keypoints = torch.stack([bbox_keypoints(objects[i].points.float()) for i in ids]).to(self.keypoints)
