"""``extractor=simulated``: keypoint hypotheses drawn from the GT pose of a BOP batch.

The sphere benchmark's protocol on a real dataset's poses, so every PnP head trains and tests on
synth, LM-O or YCB-V without an image network: ``num`` hypotheses per FPS keypoint, its
projection plus Gaussian noise ``sigma`` pixels, a ratio of them replaced by outliers uniform
over the instance's RoI. ``sigma`` and the ratio are drawn per instance from their ranges in
training (torch's generator, so ``seed_everything`` makes a run reproducible) and fixed at
``test_*`` otherwise, where the draws are keyed by (seed, scene, image, GT instance) so an
instance gets the same hypotheses whatever batch it is in. Features per hypothesis: the
camera-frame point back-projected from the GT depth at its pixel (0 where unknown or outside
the image) and its RGB.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..geometry import project, transform
from .base import Correspondences

__all__ = ["SimulatedExtractor"]


def _range(name: str, value: float | Sequence[float], lo: float, hi: float | None) -> tuple[float, float]:
    a, b = (float(value), float(value)) if isinstance(value, (int, float)) else (float(value[0]), float(value[1]))
    if not (lo <= a <= b and (hi is None or b <= hi)):
        raise ValueError(f"extractor.{name} must be a range [a, b] with {lo} <= a <= b{f' <= {hi}' if hi is not None else ''}, got {value}")
    return a, b


class SimulatedExtractor(nn.Module):
    """Simulated keypoint hypotheses (no weights, no losses).

    Args:
        num_groups: keypoints used (the first ``num_groups`` of the object's FPS keypoints).
        num: hypotheses per keypoint.
        sigma: training range of the noise (pixels); outlier_ratio: training range of the ratio.
        test_sigma, test_outlier_ratio: the fixed values outside training.
        site_out_res: zoom-in resolution (pixels) for the heads' SITE decoding.
        seed: base seed of the evaluation draws.

    Reads from the batch: ``inst`` (``R``, ``t``, ``kp3d``, ``roi_center``, ``roi_scale``,
    ``obj_id``, ``gt_id``), ``inst_image`` and per image ``rgb``, ``depth``, ``has_depth``, ``K``,
    ``scene_id``, ``im_id``.
    """

    def __init__(
        self,
        num_groups: int = 8,
        num: int = 64,
        sigma: float | Sequence[float] = (0.0, 8.0),
        outlier_ratio: float | Sequence[float] = (0.0, 0.2),
        test_sigma: float = 4.0,
        test_outlier_ratio: float = 0.1,
        site_out_res: float = 64.0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if num_groups < 1 or num < 1:
            raise ValueError(f"extractor.num_groups and extractor.num must be >= 1, got {num_groups} and {num}")
        self.num_groups, self.num = int(num_groups), int(num)
        self.sigma = _range("sigma", sigma, 0.0, None)
        self.outlier_ratio = _range("outlier_ratio", outlier_ratio, 0.0, 1.0)
        self.test_sigma = _range("test_sigma", test_sigma, 0.0, None)[0]
        self.test_outlier_ratio = _range("test_outlier_ratio", test_outlier_ratio, 0.0, 1.0)[0]
        self.site_out_res, self.seed = float(site_out_res), int(seed)

    # ----------------------------------------------------------------- draws
    def _draws(self, n: int, device: torch.device, batch: dict) -> tuple[torch.Tensor, ...]:
        """Per instance: sigma ``(n,)``, outlier ratio ``(n,)``, unit noise ``(n,G,M,2)``,
        outlier ranks' keys ``(n,G,M)``, outlier positions in [-0.5, 0.5] ``(n,G,M,2)``."""
        G, M = self.num_groups, self.num
        if self.training:
            sigma = torch.empty(n).uniform_(*self.sigma)
            ratio = torch.empty(n).uniform_(*self.outlier_ratio)
            noise, keys, pos = torch.randn(n, G, M, 2), torch.rand(n, G, M), torch.rand(n, G, M, 2) - 0.5
        else:
            sigma, ratio = torch.full((n,), self.test_sigma), torch.full((n,), self.test_outlier_ratio)
            idx = batch["inst_image"]
            ids = zip(batch["scene_id"][idx].tolist(), batch["im_id"][idx].tolist(), batch["inst"]["gt_id"].tolist())
            noise, keys, pos = [], [], []
            for s, i, g in ids:
                gen = torch.Generator().manual_seed(((self.seed * 1_000_003 + s) * 1_000_003 + i) * 1009 + g)
                noise.append(torch.randn(G, M, 2, generator=gen))
                keys.append(torch.rand(G, M, generator=gen))
                pos.append(torch.rand(G, M, 2, generator=gen) - 0.5)
            noise, keys, pos = torch.stack(noise), torch.stack(keys), torch.stack(pos)
        return tuple(x.to(device) for x in (sigma, ratio, noise, keys, pos))

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        """``{"x2d" (n,G,M,2) image pixels, "inlier" (n,G,M), "feat" (n,G,M,6)}``."""
        inst, idx = batch["inst"], batch["inst_image"]
        kp3d = inst["kp3d"][:, : self.num_groups]
        if kp3d.shape[1] < self.num_groups:
            raise ValueError(f"extractor.num_groups={self.num_groups} but the objects have {kp3d.shape[1]} keypoints (data.num_keypoints)")
        n, M = kp3d.shape[0], self.num
        K = batch["K"][idx]
        kp2d = project(transform(kp3d, inst["R"], inst["t"]), K)  # (n, G, 2) image pixels
        sigma, ratio, noise, keys, pos = self._draws(n, kp3d.device, batch)
        x2d = kp2d[:, :, None] + noise * sigma[:, None, None, None]
        # outliers: the round(ratio * M) lowest keys of each keypoint, uniform over the RoI
        rank = keys.argsort(-1).argsort(-1)
        inlier = rank >= torch.round(ratio * M)[:, None, None]
        box = inst["roi_center"][:, None, None] + pos * inst["roi_scale"][:, None, None, None]
        x2d = torch.where(inlier[..., None], x2d, box)
        return {"x2d": x2d, "inlier": inlier, "feat": self._features(x2d, batch, K)}

    @staticmethod
    def _features(x2d: torch.Tensor, batch: dict, K: torch.Tensor) -> torch.Tensor:
        """Camera-frame point from the GT depth and RGB at each hypothesis' pixel, ``(n,G,M,6)``."""
        idx = batch["inst_image"]
        _, _, H, W = batch["rgb"].shape
        uv = torch.floor(x2d + 0.5).long()
        inside = (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
        u, v = uv[..., 0].clamp(0, W - 1), uv[..., 1].clamp(0, H - 1)
        b = idx[:, None, None].expand_as(u)
        col = batch["rgb"][b, :, v, u] * inside[..., None]  # (n, G, M, 3)
        z = batch["depth"][b, 0, v, u] * inside * batch["has_depth"][b]
        fx, fy, cx, cy = (K[:, i, j][:, None, None] for i, j in ((0, 0), (1, 1), (0, 2), (1, 2)))
        xyz = torch.stack(((u - cx) / fx * z, (v - cy) / fy * z, z), -1)
        return torch.cat((xyz, col.to(xyz)), -1)

    # ---------------------------------------------------------- extractor API
    def losses(self, outputs: dict, batch: dict) -> dict[str, torch.Tensor]:
        """None: nothing to train."""
        return {}

    def correspondences(self, outputs: dict, batch: dict) -> Correspondences:
        inst = batch["inst"]
        n, G, M = outputs["x2d"].shape[:3]
        kp3d = inst["kp3d"][:, :G]
        return Correspondences(
            x2d=outputs["x2d"],
            x3d=kp3d[:, :, None].expand(n, G, M, 3).contiguous(),
            weight=torch.ones(n, G, M, device=kp3d.device),
            valid=torch.ones(n, G, M, dtype=torch.bool, device=kp3d.device),
            K=batch["K"][batch["inst_image"]],
            roi_center=inst["roi_center"],
            roi_scale=inst["roi_scale"],
            obj_id=inst["obj_id"],
            feat=outputs["feat"],
            inlier=outputs["inlier"],
            site_out_res=self.site_out_res,
        )
