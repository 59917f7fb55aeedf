"""FCN segmentation head (Long et al. 2015) and the instances it yields at test time."""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import nn

__all__ = ["SegmentationHead", "instances_from_segmentation"]


class SegmentationHead(nn.Module):
    """``(B, C_in, h, w) -> (B, num_objects + 1, h, w)`` logits; class 0 is the background."""

    def __init__(self, in_channels: int, num_objects: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, hidden, 3, padding=1, bias=False), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, num_objects + 1, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


@torch.no_grad()
def instances_from_segmentation(
    prob: torch.Tensor, obj_ids: torch.Tensor, stride: float, min_area: int = 4, pad_scale: float = 1.5
) -> dict[str, torch.Tensor]:
    """Instances from class probabilities, using no ground truth.

    Per image and object class present in the arg-max map, the largest connected component is
    the instance (one instance per object and image, as in LM-O, YCB-V and our synth set);
    components under ``min_area`` cells are dropped. Its score is the mean class probability
    over the component; its RoI is the component's box padded to a square of ``pad_scale`` x
    the longer side (the zoom-in of the datamodule).

    Args:
        prob: ``(B, C + 1, h, w)`` softmax probabilities at ``stride`` image pixels per cell.
        obj_ids: ``(C,)`` the BOP obj_id of classes 1..C.

    Returns:
        ``{"image_index" (m,), "obj_id" (m,), "score" (m,), "roi_center" (m, 2), "roi_scale" (m,),
        "bbox" (m, 4) xywh, "mask" (m, h, w) bool}`` in image pixels.
    """
    label = prob.argmax(1).cpu().numpy()
    p = prob.detach().float().cpu()
    rows = []
    for b in range(label.shape[0]):
        for c in np.unique(label[b]):
            if c == 0:
                continue
            n, comp, stats, _ = cv2.connectedComponentsWithStats((label[b] == c).astype(np.uint8), connectivity=8)
            if n < 2:
                continue
            k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
            if stats[k, cv2.CC_STAT_AREA] < min_area:
                continue
            mask = comp == k
            x, y, w, h = (float(stats[k, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
            # cells -> image pixels: cell i covers [i stride, (i + 1) stride)
            box = np.array([x * stride, y * stride, w * stride, h * stride])
            center = box[:2] + box[2:] / 2 - 0.5
            rows.append((b, int(obj_ids[c - 1]), float(p[b, c][torch.from_numpy(mask)].mean()), center,
                         pad_scale * max(box[2], box[3]), box, mask))
    dev = prob.device
    if not rows:
        h, w = label.shape[1:]
        return {"image_index": torch.zeros(0, dtype=torch.long, device=dev), "obj_id": torch.zeros(0, dtype=torch.long, device=dev),
                "score": torch.zeros(0, device=dev), "roi_center": torch.zeros(0, 2, device=dev), "roi_scale": torch.zeros(0, device=dev),
                "bbox": torch.zeros(0, 4, device=dev), "mask": torch.zeros(0, h, w, dtype=torch.bool, device=dev)}
    b, o, s, c, side, box, m = zip(*rows)
    return {
        "image_index": torch.tensor(b, dtype=torch.long, device=dev),
        "obj_id": torch.tensor(o, dtype=torch.long, device=dev),
        "score": torch.tensor(s, dtype=torch.float32, device=dev),
        "roi_center": torch.tensor(np.stack(c), dtype=torch.float32, device=dev),
        "roi_scale": torch.tensor(side, dtype=torch.float32, device=dev),
        "bbox": torch.tensor(np.stack(box), dtype=torch.float32, device=dev),
        "mask": torch.from_numpy(np.stack(m)).to(dev),
    }
