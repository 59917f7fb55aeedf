"""The synthetic sphere correspondence benchmark (Single-Stage, Hu et al. 2020; DGECN Fig. 4-5).

Protocol (DESIGN.md section 4): a 640x480 camera with f = 800 and the principal point at the
image centre; 8 keypoints at the cube corners ``0.5 (+-1, +-1, +-1)`` m; rotation from ZXZ
Euler angles ``phi, psi ~ U[0, 2pi]``, ``theta ~ U[0, pi]``; translation
``U([-2, 2]^2 x [4, 8])`` m; ``M`` random integer grid pixels, uniform over the image as in Single-Stage's simulator, each predict an
offset to every keypoint (hypothesis = pixel + offset = the keypoint's projection); a ratio of
the hypotheses of each keypoint is replaced by uniform random pixels (outliers); then Gaussian
noise ``sigma`` (pixels) is added to every hypothesis.

DGECN's addition, as we read it: the object is a textured sphere circumscribing the cube
(radius ``sqrt(3)/2`` m) in front of a gradient background, so the image and its depth are
known analytically. Every hypothesis carries the colour and the camera-frame 3D point
(back-projected rendered depth; 0 where the pixel sees the background or lies outside the
image) as ``Correspondences.feat`` = ``(X, Y, Z, R, G, B)``, read at the pixel the hypothesis
points to (``feature_at="hypothesis"``, the paper's "3D coordinates and RGB information of
k_i") or at the pixel that cast it (``feature_at="source"``). The RoI is the bounding box of the
sphere's visible silhouette, as a detector would give it.

Each sample is generated from its own seeded generator, so the splits are deterministic and
need no memory or disk: ``SphereDataset(...)[i]`` is the same on every machine.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from lightning import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from dgecn.extractors.base import Correspondences
from dgecn.objects import ObjectModel

from .resumable import EpochShuffleSampler, ResumableDataLoader

__all__ = [
    "SphereCamera",
    "SphereDataset",
    "SphereDataModule",
    "collate_correspondence_samples",
    "render_sphere",
    "render_sphere_image",
    "cube_keypoints",
]

SPHERE_OBJ_ID = 1
SPHERE_RADIUS = math.sqrt(3.0) / 2.0
# fixed texture: colour channel c = 0.5 + 0.5 sin(TEX_FREQ[c] . n + TEX_PHASE[c]), n the unit
# model-frame surface normal; frequencies of ~6 rad give a few stripes per hemisphere per channel
TEX_FREQ = np.array([[6.0, 1.5, -2.0], [-1.0, 5.5, 3.0], [2.5, -3.0, 6.5]])
TEX_PHASE = np.array([0.3, 1.7, 4.1])


def cube_keypoints() -> np.ndarray:
    """``(8, 3)`` the cube corners ``0.5 (+-1, +-1, +-1)`` in metres, in a fixed order."""
    s = np.array([-0.5, 0.5])
    return np.array([[x, y, z] for x in s for y in s for z in s], dtype=np.float64)


class SphereCamera:
    """Intrinsics and image size of the benchmark camera (pixels)."""

    def __init__(self, width: int = 640, height: int = 480, focal: float = 800.0) -> None:
        self.width, self.height, self.focal = int(width), int(height), float(focal)
        self.K = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])


def render_sphere(
    u: np.ndarray, v: np.ndarray, R: np.ndarray, t: np.ndarray, cam: SphereCamera
) -> tuple[np.ndarray, np.ndarray]:
    """Colour and camera-frame point seen at integer pixels ``(u, v)``.

    Args:
        u, v: ``(P,)`` integer pixel coordinates (column, row); outside the image gives zeros.
        R: ``(3, 3)``, t: ``(3,)`` metres, the sphere's pose (its centre is ``t``).

    Returns:
        ``rgb (P, 3)`` in [0, 1] and ``xyz (P, 3)`` metres (0 on the background / outside).
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    inside = (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    d = np.stack(((u - cam.K[0, 2]) / cam.focal, (v - cam.K[1, 2]) / cam.focal, np.ones_like(u)), -1)
    # ray x = s d (z = s) meets |x - t| = r
    a = (d * d).sum(-1)
    b = d @ t
    c = t @ t - SPHERE_RADIUS**2
    disc = b * b - a * c
    hit = inside & (disc >= 0)
    s = np.where(hit, (b - np.sqrt(np.maximum(disc, 0.0))) / a, 0.0)
    xyz = d * s[:, None]
    n_model = ((xyz - t) / SPHERE_RADIUS) @ R  # R^T (x - t) / r, row-vector form
    tex = 0.5 + 0.5 * np.sin(n_model @ TEX_FREQ.T + TEX_PHASE)
    bg = np.stack((u / cam.width, v / cam.height, 1.0 - 0.5 * (u / cam.width + v / cam.height)), -1)
    rgb = np.where(hit[:, None], tex, np.clip(bg, 0.0, 1.0))
    rgb = np.where(inside[:, None], rgb, 0.0)
    return rgb, np.where(hit[:, None], xyz, 0.0)


def _euler_zxz(phi: float, theta: float, psi: float) -> np.ndarray:
    def rz(a: float) -> np.ndarray:
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    ct, st = math.cos(theta), math.sin(theta)
    rx = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    return rz(phi) @ rx @ rz(psi)


def _check_range(name: str, value: float | Sequence[float], lo: float, hi: float | None) -> tuple[float, float]:
    """A fixed value or a ``(low, high)`` uniform range, validated against ``[lo, hi]``."""
    if isinstance(value, (int, float)):
        rng = (float(value), float(value))
    else:
        vals = [float(x) for x in value]
        if len(vals) != 2 or vals[0] > vals[1]:
            raise ValueError(f"{name} must be a number or a (low, high) pair with low <= high, got {value}")
        rng = (vals[0], vals[1])
    if rng[0] < lo or (hi is not None and rng[1] > hi):
        bound = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} must lie in {bound}, got {value}")
    return rng


class SphereDataset(Dataset):
    """One split or test condition of the sphere benchmark.

    Args:
        num_samples: number of samples.
        sigma: Gaussian noise std in pixels, fixed or a ``(low, high)`` uniform range; >= 0.
        outlier_ratio: fraction of each keypoint's hypotheses replaced by random pixels, fixed or
            a range, in [0, 1].
        num_hypotheses: ``M`` hypotheses per keypoint, >= 4.
        seed: base seed; sample ``i`` uses ``numpy.random.default_rng([seed, stream, i])``.
        stream: distinguishes splits/conditions with the same base seed.
        camera: the benchmark camera.
        site_out_res: nominal zoom-in resolution for SITE; by default ``2 f r`` so that
            ``delta_z`` is about 1 for an untruncated sphere.
        feature_at: read ``feat`` at the hypothesis (``"hypothesis"``) or at the pixel that
            cast it (``"source"``).
    """

    def __init__(
        self,
        num_samples: int,
        sigma: float | Sequence[float],
        outlier_ratio: float | Sequence[float],
        num_hypotheses: int = 200,
        seed: int = 0,
        stream: int = 0,
        camera: SphereCamera | None = None,
        site_out_res: float | None = None,
        feature_at: str = "hypothesis",
    ) -> None:
        if feature_at not in ("hypothesis", "source"):
            raise ValueError(f"feature_at must be 'hypothesis' or 'source', got {feature_at!r}")
        self.feature_at = feature_at
        if num_samples < 0:
            raise ValueError(f"num_samples must be >= 0, got {num_samples}")
        if num_hypotheses < 4:
            raise ValueError(f"num_hypotheses (M) must be >= 4, got {num_hypotheses}")
        self.sigma = _check_range("sigma", sigma, 0.0, None)
        self.outlier_ratio = _check_range("outlier_ratio", outlier_ratio, 0.0, 1.0)
        self.num_samples = int(num_samples)
        self.M = int(num_hypotheses)
        self.seed, self.stream = int(seed), int(stream)
        self.cam = camera or SphereCamera()
        self.site_out_res = float(site_out_res or 2.0 * self.cam.focal * SPHERE_RADIUS)
        self.keypoints = cube_keypoints()

    def __len__(self) -> int:
        return self.num_samples

    def _pose(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        phi, psi = rng.uniform(0, 2 * math.pi, size=2)
        theta = rng.uniform(0, math.pi)
        t = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(4, 8)])
        return _euler_zxz(phi, theta, psi), t

    def _silhouette_box(self, t: np.ndarray) -> np.ndarray | None:
        """``(x1, y1, x2, y2)`` pixels: bounding box of the sphere's silhouette clipped to the
        image (from 128 points of the tangency circle), or ``None`` if it is not in the image."""
        cam = self.cam
        d2 = t @ t
        centre = t * (1.0 - SPHERE_RADIUS**2 / d2)
        rho = SPHERE_RADIUS * math.sqrt(1.0 - SPHERE_RADIUS**2 / d2)
        n = t / math.sqrt(d2)
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        ang = np.linspace(0.0, 2.0 * math.pi, 128, endpoint=False)
        rim = centre + rho * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b)
        uv = rim[:, :2] / rim[:, 2:] * cam.focal + cam.K[:2, 2]
        lo = np.maximum(uv.min(0), -0.5)
        hi = np.minimum(uv.max(0), [cam.width - 0.5, cam.height - 0.5])
        if (hi - lo < 2.0).any():
            return None
        return np.concatenate((lo, hi))

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.num_samples:
            raise IndexError(f"sample index {i} out of range [0, {self.num_samples})")
        rng = np.random.default_rng([self.seed, self.stream, int(i)])
        cam, M, G = self.cam, self.M, len(self.keypoints)
        while True:  # a pose whose sphere is visible (rarely rejected at the image corners)
            R, t = self._pose(rng)
            box = self._silhouette_box(t)
            if box is not None:
                break
        pix = np.stack((rng.integers(0, cam.width, M), rng.integers(0, cam.height, M)), -1)
        sigma = rng.uniform(*self.sigma)
        ratio = rng.uniform(*self.outlier_ratio)
        kp_cam = self.keypoints @ R.T + t
        kp2d = kp_cam[:, :2] / kp_cam[:, 2:] * cam.focal + cam.K[:2, 2]  # (G, 2)
        # every source pixel predicts every keypoint: hypothesis = pixel + (kp - pixel) offset = kp
        x2d = np.broadcast_to(kp2d[:, None], (G, M, 2)).copy()
        inlier = np.ones((G, M), dtype=bool)
        n_out = int(round(ratio * M))
        out_idx = np.argsort(rng.random((G, M)), axis=1)[:, :n_out]  # n_out distinct per keypoint
        np.put_along_axis(inlier, out_idx, False, axis=1)
        x2d[~inlier] = rng.uniform((0, 0), (cam.width, cam.height), size=(G * n_out, 2))
        x2d += rng.normal(0.0, 1.0, size=x2d.shape) * sigma
        # features: what the rendered image and depth show at the (nearest) hypothesis pixel or
        # at the source pixel
        if self.feature_at == "hypothesis":
            uv = np.floor(x2d.reshape(-1, 2) + 0.5).astype(np.int64)
        else:
            uv = np.broadcast_to(pix[None], (G, M, 2)).reshape(-1, 2)
        rgb, xyz = render_sphere(uv[:, 0], uv[:, 1], R, t, cam)
        feat = np.concatenate((xyz, rgb), -1).reshape(G, M, 6)
        box_lo, box_hi = box[:2], box[2:]
        f32 = torch.float32
        return {
            "x2d": torch.as_tensor(x2d, dtype=f32),
            "x3d": torch.as_tensor(np.broadcast_to(self.keypoints[:, None], (G, M, 3)).copy(), dtype=f32),
            "weight": torch.ones(G, M, dtype=f32),
            "valid": torch.ones(G, M, dtype=torch.bool),
            "feat": torch.as_tensor(feat, dtype=f32),
            "inlier": torch.as_tensor(inlier),
            "pixels": torch.as_tensor(pix, dtype=torch.long),  # (M, 2) source pixels
            "K": torch.as_tensor(cam.K, dtype=f32),
            "roi_center": torch.as_tensor((box_lo + box_hi) / 2.0, dtype=f32),
            "roi_scale": torch.tensor(float((box_hi - box_lo).max()), dtype=f32),
            "obj_id": torch.tensor(SPHERE_OBJ_ID),
            "R_gt": torch.as_tensor(R, dtype=f32),
            "t_gt": torch.as_tensor(t, dtype=f32),
            "kp2d_gt": torch.as_tensor(kp2d, dtype=f32),
            "sigma": torch.tensor(sigma, dtype=f32),
            "outlier_ratio": torch.tensor(ratio, dtype=f32),
            "site_out_res": self.site_out_res,
        }


_CORR_KEYS = ("x2d", "x3d", "weight", "valid", "K", "roi_center", "roi_scale", "obj_id", "feat", "inlier")


def collate_correspondence_samples(samples: list[dict]) -> dict:
    """Stack samples; the correspondence fields become one ``Correspondences`` under ``"corr"``."""
    out = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k != "site_out_res"}
    corr = Correspondences(**{k: out.pop(k) for k in _CORR_KEYS if k != "K"}, K=out["K"], site_out_res=samples[0]["site_out_res"])
    out["corr"] = corr
    return out


class SphereDataModule(LightningDataModule):
    """Train/val/test splits of the sphere benchmark (``data=sphere``).

    Train and val draw ``sigma ~ U[0, train_sigma_max]`` and outlier ratios
    ``~ U[0, train_outlier_max]`` per sample; test has one dataloader per condition
    ``(sigma, outlier_ratio)`` of ``test_sigmas x test_outlier_ratio`` with ``num_test``
    samples each.
    """

    def __init__(
        self,
        num_train: int = 20000,
        num_val: int = 1000,
        num_test: int = 2000,
        train_sigma_max: float = 15.0,
        train_outlier_max: float = 0.3,
        test_sigmas: Sequence[float] = (0, 3, 6, 9, 12, 15),
        test_outlier_ratio: float | Sequence[float] = (0.1, 0.3),
        num_hypotheses: int = 200,
        num_keypoints: int = 8,
        image_size: Sequence[int] = (640, 480),
        focal: float = 800.0,
        feature_at: str = "hypothesis",
        batch_size: int = 64,
        num_workers: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if feature_at not in ("hypothesis", "source"):
            raise ValueError(f"data.feature_at must be 'hypothesis' or 'source', got {feature_at!r}")
        self.feature_at = feature_at
        for name, value in (("num_train", num_train), ("num_val", num_val), ("num_test", num_test)):
            if int(value) < 0:
                raise ValueError(f"data.{name} must be >= 0, got {value}")
        if num_keypoints != 8:
            raise ValueError(f"data.num_keypoints must be 8 for the sphere benchmark (the cube corners), got {num_keypoints}")
        if batch_size < 1:
            raise ValueError(f"data.batch_size must be >= 1, got {batch_size}")
        _check_range("data.train_sigma_max", train_sigma_max, 0.0, None)
        _check_range("data.train_outlier_max", train_outlier_max, 0.0, 1.0)
        ratios = [float(test_outlier_ratio)] if isinstance(test_outlier_ratio, (int, float)) else [float(r) for r in test_outlier_ratio]
        sigmas = [float(test_sigmas)] if isinstance(test_sigmas, (int, float)) else [float(s) for s in test_sigmas]
        for s in sigmas:
            _check_range("data.test_sigmas", s, 0.0, None)
        for r in ratios:
            _check_range("data.test_outlier_ratio", r, 0.0, 1.0)
        if num_hypotheses < 4:
            raise ValueError(f"data.num_hypotheses (M) must be >= 4, got {num_hypotheses}")
        self.camera = SphereCamera(*image_size, focal=focal)
        self.image_width = float(image_size[0])
        self.test_conditions = [{"sigma": s, "outlier_ratio": r} for r in ratios for s in sigmas]
        self.num_train, self.num_val, self.num_test = int(num_train), int(num_val), int(num_test)
        self.train_range = ((0.0, float(train_sigma_max)), (0.0, float(train_outlier_max)))
        self.M, self.seed = int(num_hypotheses), int(seed)
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        kp = torch.as_tensor(cube_keypoints(), dtype=torch.float32)
        self.objects = {
            SPHERE_OBJ_ID: ObjectModel(
                obj_id=SPHERE_OBJ_ID, points=kp, diameter=math.sqrt(3.0), symmetric=False, keypoints=kp, name="sphere"
            )
        }

    def render_image(self, R: torch.Tensor, t: torch.Tensor) -> np.ndarray:
        """``(H, W, 3)`` float image of the object at pose ``R (3,3)``, ``t (3,)`` (for visualisation)."""
        return render_sphere_image(R.detach().double().cpu().numpy(), t.detach().double().cpu().numpy(), self.camera)[0]

    def _dataset(self, n: int, sigma, ratio, stream: int) -> SphereDataset:
        return SphereDataset(n, sigma, ratio, self.M, self.seed, stream, self.camera, feature_at=self.feature_at)

    def setup(self, stage: str | None = None) -> None:
        self.train_set = self._dataset(self.num_train, *self.train_range, stream=0)
        self.val_set = self._dataset(self.num_val, *self.train_range, stream=1)
        self.test_sets = [
            self._dataset(self.num_test, c["sigma"], c["outlier_ratio"], stream=100 + i) for i, c in enumerate(self.test_conditions)
        ]

    def _loader(self, ds: Dataset, shuffle: bool) -> DataLoader:
        return DataLoader(
            ds,
            batch_size=self.batch_size,
            shuffle=shuffle,
            num_workers=self.num_workers,
            collate_fn=collate_correspondence_samples,
            persistent_workers=self.num_workers > 0,
        )

    def train_dataloader(self) -> DataLoader:
        """Shuffled per epoch from the run's seed; resumable mid-epoch (``datamodules/resumable.py``)."""
        return ResumableDataLoader(self.train_set, sampler=EpochShuffleSampler(len(self.train_set), torch.initial_seed()), batch_size=self.batch_size,
                                   num_workers=self.num_workers, collate_fn=collate_correspondence_samples, persistent_workers=self.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, shuffle=False)

    def test_dataloader(self) -> list[DataLoader]:
        return [self._loader(ds, shuffle=False) for ds in self.test_sets]


def render_sphere_image(R: np.ndarray, t: np.ndarray, cam: SphereCamera) -> tuple[np.ndarray, np.ndarray]:
    """The benchmark image (paper Fig. 4): ``rgb (H, W, 3)`` in [0, 1] and ``depth (H, W)`` metres."""
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    rgb, xyz = render_sphere(u.ravel(), v.ravel(), R, t, cam)
    return rgb.reshape(cam.height, cam.width, 3), xyz[:, 2].reshape(cam.height, cam.width)
