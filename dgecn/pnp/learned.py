"""``LearnedPnPHead``: what every learned PnP head shares (the recipe of ``docs/fig5_cpu.md``).

A subclass only maps the correspondences and their ``ClusterFrame`` to 9 raw numbers
(``regress``); this base builds the frame, adds the rotation prior, decodes the pose and
refines it at test time. The choices are ablatable from the command line:

* ``pnp.robust_init=meanshift|none``: robust cluster centres and memberships, or plain means;
* ``pnp.rot6d=rows|cols``: the 6D rotation read as rows or columns;
* ``pnp.rot_init=affine|none``: add the weak-perspective rotation (``decode.affine_rotation``);
* ``pnp.translation=lsq|cluster|site|depth``: closed-form least squares given R, the cluster
  frame, GDR-Net's SITE relative to the RoI, or ``lsq``'s ray at the depth of the hypotheses'
  3D points plus a regressed offset;
* ``pnp.refine=gn|none`` (+ ``refine_iterations``, ``refine_differentiable``): LM on the
  centroids outside training. With ``translation=depth`` the refined pose keeps LM's rotation
  and ray and is put back at the depth map's range (``decode.depth_translation`` with the
  head's regressed offset): the centroids' spread sets the rotation well and the range badly.
"""

from __future__ import annotations

import abc

import torch
from torch import nn

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate
from .clusters import ROBUST_INITS, ClusterFrame, cluster_frame
from .decode import ROT6D, ROT_INITS, TRANSLATIONS, affine_rot6d, check_choice, decode_pose, depth_translation
from .refine import REFINES, refine_on_centroids

__all__ = ["LearnedPnPHead", "PoseOutput"]


class PoseOutput(nn.Linear):
    """``Linear(in, 9)``: 6 rotation numbers then 3 translation numbers, initialised so that
    the head starts at its prior: the identity rotation (or a zero correction of the affine
    prior), the RoI centre at unit SITE depth (or the cluster frame's own estimate).
    Small random weights (x 0.1): zero weights stall the layers below for many steps."""

    def __init__(self, in_dim: int, rot_init: str, translation: str) -> None:
        super().__init__(in_dim, 9)
        with torch.no_grad():
            self.weight.mul_(0.1)
            self.bias.zero_()
            if rot_init == "none":
                self.bias[:6] = torch.tensor([1.0, 0, 0, 0, 1.0, 0])
            if translation == "site":
                self.bias[8] = 1.0


class LearnedPnPHead(PnPHead):
    """Base of the learned heads: cluster frame -> ``regress`` -> rotation prior -> decoding ->
    test-time refinement. See the module docstring for the options.

    Args:
        robust_init, rot6d, rot_init, translation, refine: the options above.
        meanshift_iterations: mean-shift iterations of the robust front end.
        meanshift_h_max: the largest mean-shift bandwidth, in RoI units (the bandwidth is 2.5x
            the cluster's spread up to this; 0.15 clamped it for distant objects at high noise).
        refine_iterations: the most LM iterations of ``refine=gn`` (it stops when converged).
        refine_differentiable: the refined pose carries implicit-function gradients to the
            centroids (else it is detached).
    """

    differentiable = True

    def __init__(
        self,
        robust_init: str = "meanshift",
        rot6d: str = "rows",
        rot_init: str = "affine",
        translation: str = "lsq",
        refine: str = "none",
        meanshift_iterations: int = 4,
        meanshift_h_max: float = 0.3,
        refine_iterations: int = 10,
        refine_differentiable: bool = True,
    ) -> None:
        super().__init__()
        self.robust_init = check_choice("robust_init", robust_init, ROBUST_INITS)
        self.rot6d = check_choice("rot6d", rot6d, ROT6D)
        self.rot_init = check_choice("rot_init", rot_init, ROT_INITS)
        self.translation = check_choice("translation", translation, TRANSLATIONS)
        self.refine = check_choice("refine", refine, REFINES)
        if meanshift_iterations < 1 or refine_iterations < 1:
            raise ValueError(f"pnp.meanshift_iterations and pnp.refine_iterations must be >= 1, got {meanshift_iterations}, {refine_iterations}")
        if not 0 < meanshift_h_max <= 1:
            raise ValueError(f"pnp.meanshift_h_max must be in (0, 1] (RoI units), got {meanshift_h_max}")
        self.meanshift_iterations, self.refine_iterations = meanshift_iterations, refine_iterations
        self.meanshift_h_max = meanshift_h_max
        self.refine_differentiable = refine_differentiable

    def pose_output(self, in_dim: int) -> PoseOutput:
        return PoseOutput(in_dim, self.rot_init, self.translation)

    def frame(self, corr: Correspondences) -> ClusterFrame:
        return cluster_frame(corr, self.robust_init, self.meanshift_iterations, h_max=self.meanshift_h_max)

    @abc.abstractmethod
    def regress(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        """``(N, 9)`` raw outputs (6D rotation or its correction, translation parameters)."""

    def forward(self, corr: Correspondences) -> PoseEstimate:
        frame = self.frame(corr)
        raw = self.regress(corr, frame)
        rot6d = raw[:, :6]
        if self.rot_init == "affine":
            rot6d = rot6d + affine_rot6d(frame, self.rot6d)
        R, t = decode_pose(rot6d, raw[:, 6:], corr, frame, self.rot6d, self.translation)
        if self.refine == "gn" and not self.training:
            R, t, _ = refine_on_centroids(R, t, frame, corr.K, self.refine_iterations, self.refine_differentiable)
            if self.translation == "depth":
                t = depth_translation(R, t, raw[:, 8], corr, frame)
        return PoseEstimate(R=R, t=t, valid=frame.gvalid.any(-1))
