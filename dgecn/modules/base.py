"""``PoseModule``: the base of every LightningModule that estimates poses.

It owns what all of them share: the object table and the pose loss L_p on it, validation and
test metrics (one ``PoseMetrics`` per test condition of the datamodule), the ``test_summary``
that ``metrics.json`` is written from, the per-instance BOP result rows of the test split
(written to CSV by ``callbacks.BOPResultsWriter``; modules do no file I/O), skipping a step
whose loss is not finite, and the optimiser / scheduler set-up. A subclass adds its losses
(``training_losses``), how it estimates poses (``estimate``) and whether it trains.
"""

from __future__ import annotations

import abc
import inspect
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from lightning import LightningModule
from lightning.pytorch.trainer.states import TrainerFn
from torch import nn

from ..losses import point_matching_loss
from ..metrics import MEDIAN_KEYS, PART_KEYS, PoseMetrics
from ..objects import ObjectModel, ObjectTable
from ..pnp.base import PoseEstimate

__all__ = ["PoseModule", "PoseTargets", "build_part", "parts_differences", "pose_targets"]


def _plain(x: Any) -> Any:
    """Config containers (OmegaConf's DictConfig / ListConfig) -> plain dicts and lists."""
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, Sequence) and not isinstance(x, (str, bytes)):
        return [_plain(v) for v in x]
    return x


def build_part(part: nn.Module | Callable[..., nn.Module] | None, objects: Mapping[int, ObjectModel]) -> nn.Module | None:
    """A module part from its config: an ``nn.Module`` as is, a ``_partial_`` (an extractor
    that is built for the dataset's objects) called with ``objects``."""
    if part is None or isinstance(part, nn.Module):
        return part
    return part(objects=dict(objects))


def check_head_reads_extractor(extractor: nn.Module | None, head: nn.Module) -> None:
    """Fail at build time, naming both, when ``head`` cannot read what ``extractor`` gives: a
    keypoint-only head (``needs_keypoint_groups``) on dense 3D points per group, or a head that
    reads ``in_channels`` map channels from an extractor whose maps have another count or that
    gives none, or a head with ``pnp.translation=depth`` on an extractor whose hypotheses carry
    no depth (``gives_depth_points``)."""
    if extractor is None:
        return
    ext, hd = type(extractor).__name__, type(head).__name__
    if getattr(head, "translation", None) == "depth" and not getattr(extractor, "gives_depth_points", True):
        raise ValueError(f"pnp head {hd} with pnp.translation=depth reads the hypotheses' depth, but extractor {ext} gives none: "
                         "use pnp.translation=lsq (or an extractor with a depth network, extractor=dgecn)")
    if getattr(head, "needs_keypoint_groups", False) and getattr(extractor, "dense_x3d", False):
        raise ValueError(f"pnp head {hd} needs keypoint groups (one 3D point per group), but extractor {ext} gives a dense 3D point per hypothesis")
    want = getattr(head, "in_channels", None) if getattr(head, "read_maps", False) else None
    if want is not None and hasattr(extractor, "map_channels"):
        have = extractor.map_channels
        if have is None:
            raise ValueError(f"pnp head {hd} reads dense maps (pnp.in_channels={want}), but extractor {ext} gives none: set pnp.in_channels=null (splat its hypotheses)")
        if have != want:
            raise ValueError(f"pnp head {hd} reads {want} map channels (pnp.in_channels), but extractor {ext} gives {have}: set pnp.in_channels={have}")


@dataclass
class PoseTargets:
    """The ground-truth instances of a batch, one row per instance a module estimates.

    Attributes:
        obj_id: ``(N,)`` BOP object ids.
        K: ``(N, 3, 3)`` intrinsics of each instance's image.
        R, t: ``(N, 3, 3)``, ``(N, 3)`` metres, GT model-to-camera pose.
        scene_id, im_id: ``(N,)`` BOP scene / image of each instance, or ``None`` (the sphere
            benchmark has no BOP images).
    """

    obj_id: torch.Tensor
    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    scene_id: torch.Tensor | None = None
    im_id: torch.Tensor | None = None


def pose_targets(batch: dict) -> PoseTargets:
    """GT instances of a BOP batch (``inst`` + ``inst_image``) or a correspondence batch
    (``corr`` + ``R_gt``/``t_gt``, the sphere benchmark)."""
    if "inst" in batch:
        idx = batch["inst_image"]
        inst = batch["inst"]
        return PoseTargets(inst["obj_id"], batch["K"][idx], inst["R"], inst["t"], batch["scene_id"][idx], batch["im_id"][idx])
    if "corr" in batch:
        corr = batch["corr"]
        return PoseTargets(corr.obj_id, corr.K, batch["R_gt"], batch["t_gt"])
    raise KeyError(f"a batch needs 'inst' (BOP data) or 'corr' (a correspondence benchmark); got keys {sorted(batch)}")


def parts_differences(saved: Mapping[str, str], built: Mapping[str, str], prefix: str = "") -> list[str]:
    """The entries of two ``dgecn_parts`` records (a checkpoint's, the config's) that differ,
    each as ``"key: checkpoint A vs config B"`` (``default`` where one side lacks the key),
    sorted by key; only the keys that start with ``prefix`` when it is given."""
    return [f"{k}: checkpoint {saved.get(k, 'default')} vs config {built.get(k, 'default')}"
            for k in sorted(set(saved) | set(built)) if k.startswith(prefix) and saved.get(k) != built.get(k)]


def _flatten_names(tree: Mapping, option: str, prefix: str = "") -> dict[str, float]:
    """``{extractor: {backbone: 0.1}}`` -> ``{"extractor.backbone": 0.1}`` (dotted keys pass through);
    a leaf that is not a number raises ``ValueError`` naming ``option``."""
    out: dict[str, float] = {}
    for k, v in tree.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= _flatten_names(v, option, name + ".")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[name] = float(v)
        else:
            raise ValueError(f"{option}.{name}: expected a number (an LR factor), got {v!r}")
    return out


class PoseModule(LightningModule, abc.ABC):
    """Base LightningModule of the pose estimators (``PnPStage``, ``DGECN``, ...).

    Subclasses implement ``estimate(batch) -> PoseEstimate`` (one row per ``pose_targets(batch)``
    row), ``training_losses(batch) -> {name: term}`` with the weighted total under ``"loss"``
    (each term is logged as ``train/<name>``) and the ``trains`` property; they may add
    ``validation_losses(batch, est)``.

    Args:
        objects: ``obj_id -> ObjectModel`` of the dataset.
        optimizer: partial optimizer (``_partial_: true``), called with the trainable parameters.
        scheduler: partial LR scheduler, called with the optimizer, or ``None``.
        scheduler_interval: ``step`` or ``epoch``: when the scheduler steps; a ``step`` scheduler
            is called with ``total_steps`` (the trainer's estimated stepping batches).
        loss_num_points: at most this many model points per object in L_p.
        symmetric_loss: minimise L_p over the objects' symmetries.
        rotation_term: weight of the rotation-only term ``L_p(R, t_gt)`` added to L_p. At
            initialisation the gradient of L_p is dominated by the translation (8-45x the
            rotation part on the sphere benchmark); the term gives the rotation its own signal
            and steadied training across seeds. 0 = the paper's L_p alone.
        image_width: pixels, the images' width (``dgecn.run.build`` passes the datamodule's):
            scales the BOP MSPD thresholds of the metrics.
        max_skipped_steps: a run whose loss is non-finite this many steps in a row stops with
            ``FloatingPointError`` (a single bad step is skipped and counted).
        init_from: ``{depth | extractor | head: checkpoint path}``: read by ``dgecn.run.build``
            and loaded with ``init_parts`` (kept here so the config has one place for it).
        freeze: submodule names not to train (``freeze``), applied by the subclass once its parts exist.
        lr_scales: ``{submodule name: factor}``: that part's learning rate is the optimiser's times
            the factor (the longest matching name wins), e.g. ``{"extractor.backbone": 0.1}`` to
            fine-tune a pretrained backbone gently; the scheduler scales every group alike. Nested
            mappings name the same (``{extractor: {backbone: 0.1}}``, as a YAML or Hydra override
            writes it: ``+model.lr_scales.extractor.backbone=0.1``).
        bn_eval: submodule names whose BatchNorm layers stay in eval mode while training (their
            running statistics, e.g. ImageNet's, normalise every batch and are not updated; the
            affine weights still train): the full images and the RoI crops, which share the
            backbone, then see the same normalisation in training and at test time.
    """

    def __init__(
        self,
        objects: Mapping[int, ObjectModel],
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
        scheduler: Callable[..., Any] | None = None,
        scheduler_interval: str = "epoch",
        loss_num_points: int = 500,
        symmetric_loss: bool = True,
        rotation_term: float = 0.0,
        image_width: float = 640.0,
        max_skipped_steps: int = 20,
        init_from: Mapping[str, str | None] | None = None,
        freeze: list[str] | tuple[str, ...] = (),
        lr_scales: Mapping[str, float] | None = None,
        bn_eval: list[str] | tuple[str, ...] = (),
    ) -> None:
        super().__init__()
        self.init_from = {k: v for k, v in dict(init_from or {}).items() if v}
        self.freeze_names = list(freeze)
        self.lr_scales = _flatten_names(lr_scales or {}, "model.lr_scales")
        bad = {k: v for k, v in self.lr_scales.items() if not v >= 0}
        if bad:
            raise ValueError(f"model.lr_scales: factors must be >= 0, got {bad}")
        self.bn_eval_names = list(bn_eval)
        if scheduler_interval not in ("step", "epoch"):
            raise ValueError(f"model.scheduler_interval must be 'step' or 'epoch', got {scheduler_interval!r}")
        if max_skipped_steps < 1:
            raise ValueError(f"model.max_skipped_steps must be >= 1, got {max_skipped_steps}")
        if rotation_term < 0:
            raise ValueError(f"model.rotation_term must be >= 0, got {rotation_term}")
        self.rotation_term = rotation_term
        self.objects = dict(objects)
        self.table = ObjectTable(self.objects, loss_num_points)
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.scheduler_interval = scheduler_interval
        self.symmetric_loss = symmetric_loss
        self.max_skipped_steps = max_skipped_steps
        self.skipped_steps = 0
        self._skipped_in_a_row = 0
        self.image_width = float(image_width)
        # no BOP19 AR in validation: MSSD / MSPD over every symmetry (315 for synth's cone) were a
        # third of a validation's time, and model selection reads ADD; the test reports AR
        self.val_metrics = PoseMetrics(self.objects, image_width=self.image_width, bop19=False)
        self.test_metrics = nn.ModuleList()
        self.test_conditions: list[dict] = []
        self.test_summary: dict = {}
        self.test_results: list[dict] = []
        self.val_history: list[dict] = []
        self._fit_start: float | None = None
        self._elapsed_before = 0.0  # wall time of the fit before the checkpoint a run resumed from

    def save_plain_hyperparameters(self, ignore: list[str]) -> None:
        """``save_hyperparameters`` of the caller's arguments with config containers made plain,
        so checkpoints load with ``torch.load(weights_only=True)``."""
        self.save_hyperparameters(ignore=ignore, logger=False, frame=inspect.currentframe().f_back)
        for k in list(self.hparams):
            self.hparams[k] = _plain(self.hparams[k])

    # --------------------------------------------------------------- subclass API
    @property
    @abc.abstractmethod
    def trains(self) -> bool:
        """Whether fitting changes anything (the module has weights its losses train)."""

    @property
    def reads_xyz_targets(self) -> bool:
        """Whether training or evaluation reads the datamodule's per-instance xyz / region maps
        (an extractor that says so, GDR-Net's); a BOP datamodule skips making them otherwise."""
        return bool(getattr(getattr(self, "extractor", None), "reads_xyz_targets", False))

    @abc.abstractmethod
    def estimate(self, batch: dict) -> PoseEstimate:
        """One pose per row of ``pose_targets(batch)``."""

    @abc.abstractmethod
    def training_losses(self, batch: dict) -> dict[str, torch.Tensor]:
        """Named loss terms, with the weighted total under ``"loss"``."""

    def validation_losses(self, batch: dict, est: PoseEstimate) -> dict[str, torch.Tensor]:
        """Loss terms to log under ``val/`` (none by default)."""
        return {}

    # ------------------------------------------------------------------ losses
    def pose_loss(self, est: PoseEstimate, targets: PoseTargets) -> torch.Tensor:
        """L_p: mean over instances of the point-matching loss (symmetry-aware if enabled), plus
        ``rotation_term x L_p(R, t_gt)``."""
        rows = self.table.index(targets.obj_id)
        sym = self.symmetric_loss and self.table.has_symmetries
        sym_R, sym_t = (self.table.sym_R[rows], self.table.sym_t[rows]) if sym else (None, None)
        pts = self.table.points[rows]
        loss = point_matching_loss(est.R, est.t, targets.R, targets.t, pts, sym_R, sym_t).mean()
        if self.rotation_term > 0:
            loss = loss + self.rotation_term * point_matching_loss(est.R, targets.t, targets.R, targets.t, pts, sym_R, sym_t).mean()
        return loss

    # -------------------------------------------------------------------- train
    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor | None:
        terms = self.training_losses(batch)
        n = int(pose_targets(batch).obj_id.shape[0])
        loss = terms["loss"]
        if not torch.isfinite(loss):
            self.skipped_steps += 1
            self._skipped_in_a_row += 1
            self.log("train/skipped_steps", float(self.skipped_steps), batch_size=n)
            if self._skipped_in_a_row >= self.max_skipped_steps:
                bad = [k for k, v in terms.items() if not torch.isfinite(v).all()]
                raise FloatingPointError(
                    f"the loss was non-finite {self._skipped_in_a_row} steps in a row (terms {bad}, step {self.global_step}); "
                    "stopping. Try a lower model.optimizer.lr or trainer.gradient_clip_val."
                )
            return None  # Lightning skips backward and the optimiser step
        for k, v in terms.items():
            self.log(f"train/{k}", v.detach() if k != "loss" else v, prog_bar=k == "loss", batch_size=n)
        return loss

    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """A non-finite gradient (with a finite loss) skips the step as a non-finite loss does:
        the gradients are dropped, so the optimiser leaves every weight (and its moments) as it
        was, and the step is counted in ``train/skipped_steps``."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:  # a skipped step (non-finite loss): nothing to check, nothing to reset
            return
        if bool(torch.stack([torch.isfinite(g).all() for g in grads]).all()):
            self._skipped_in_a_row = 0  # a good step ends a run of skipped ones
            return
        bad = [name for name, p in self.named_parameters() if p.grad is not None and not bool(torch.isfinite(p.grad).all())]
        for p in self.parameters():
            p.grad = None
        self.skipped_steps += 1
        self._skipped_in_a_row += 1
        self.log("train/skipped_steps", float(self.skipped_steps))
        if self._skipped_in_a_row >= self.max_skipped_steps:
            raise FloatingPointError(
                f"the gradient was non-finite {self._skipped_in_a_row} steps in a row (e.g. {bad[:3]}, step {self.global_step}); "
                "stopping. Try a lower model.optimizer.lr or trainer.gradient_clip_val."
            )

    def on_fit_start(self) -> None:
        self._fit_start = time.perf_counter() - self._elapsed_before

    def on_train_start(self) -> None:
        """Lightning never calls ``train()`` at the start of a fit (the module trains in the mode
        it was built in, and each validation restores the modes it found): apply ours here, so
        the frozen and ``bn_eval`` parts are in eval mode from the first step on."""
        self.train()

    # ------------------------------------------------------------------ metrics
    def _update(self, metric: PoseMetrics, est: PoseEstimate, targets: PoseTargets) -> None:
        metric.update(targets.obj_id, est.R.detach(), est.t.detach(), targets.R, targets.t, targets.K, est.valid)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        est = self.estimate(batch)
        targets = pose_targets(batch)
        for k, v in self.validation_losses(batch, est).items():
            self.log(f"val/{k}", v, batch_size=int(targets.obj_id.shape[0]))
        self._update(self.val_metrics, est, targets)

    def on_validation_epoch_end(self) -> None:
        m = self.val_metrics.compute()
        self.val_metrics.reset()
        if not m["mean"]:
            return
        self.log("val/add_mean", m["add_mean"], prog_bar=True)
        self.log("val/add_recall_0.1d", m["mean"]["ad_0.1d"], prog_bar=True)
        if not self.trainer.sanity_checking:  # one row per validation, for metrics.json's fit block
            self.val_history.append({"epoch": int(self.current_epoch), "step": int(self.global_step), "add_mean": float(m["add_mean"]),
                                     **{k: float(v) for k, v in m["mean"].items()}})
        self.log("val/rep_recall_5px", m["mean"]["rep_5px"])
        for k in (*MEDIAN_KEYS, *PART_KEYS):  # rotation (radians) / translation / depth (metres) errors, and the recall each half allows: which part is off
            if k in m["mean"] and m["mean"][k] == m["mean"][k]:
                self.log(f"val/{k}", m["mean"][k])
        if self._fit_start is not None:  # for curves against wall time
            self.log("val/elapsed_s", time.perf_counter() - self._fit_start)
        if len(m["per_object"]) > 1:
            for obj_id, row in m["per_object"].items():
                self.log(f"val/add_recall_0.1d/{self._label(obj_id)}", row["ad_0.1d"])

    def _label(self, obj_id: str | int) -> str:
        o = self.objects.get(int(obj_id))
        return o.label if o is not None else str(obj_id)

    # --------------------------------------------------------------------- test
    def on_test_start(self) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        conditions = list(getattr(dm, "test_conditions", None) or [{}])
        self.test_conditions = conditions
        self.test_metrics = nn.ModuleList([PoseMetrics(self.objects, image_width=self.image_width) for _ in conditions]).to(self.device)
        self.test_results = []

    def test_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> None:
        start = time.perf_counter()
        est = self.estimate(batch)
        elapsed = time.perf_counter() - start
        targets = pose_targets(batch)
        self._update(self.test_metrics[dataloader_idx], est, targets)
        if targets.scene_id is not None:
            self._collect_results(est, targets, elapsed)

    def _collect_results(self, est: PoseEstimate, targets: PoseTargets, elapsed: float) -> None:
        """BOP result rows of the valid estimates; ``time`` = the batch's time per image."""
        images = {(int(s), int(i)) for s, i in zip(targets.scene_id.tolist(), targets.im_id.tolist())}
        per_image = elapsed / max(len(images), 1)
        score = est.score
        for k in torch.nonzero(est.valid).flatten().tolist():
            self.test_results.append({
                "scene_id": int(targets.scene_id[k]),
                "im_id": int(targets.im_id[k]),
                "obj_id": int(targets.obj_id[k]),
                "score": float(score[k]) if score is not None else 1.0,
                "R": est.R[k].detach().double().cpu().numpy(),
                "t": est.t[k].detach().double().cpu().numpy(),
                "time": per_image,
            })

    def on_test_epoch_end(self) -> None:
        rows = []
        for cond, metric in zip(self.test_conditions, self.test_metrics):
            m = metric.compute()
            if not m["mean"]:
                continue
            row = {
                **cond,
                "add_mean": m["add_mean"],
                "add_recall_0.1d": m["mean"]["ad_0.1d"],
                "rep_recall_5px": m["mean"]["rep_5px"],
                **{k: m["mean"][k] for k in ("auc_adds", "auc_ad", "ar_mssd", "ar_mspd", "ar", *MEDIAN_KEYS, *PART_KEYS) if k in m["mean"]},
                "n": m["mean"]["n"],
                "n_invalid": m["n_invalid"],
                "per_object": {self._label(k): v for k, v in m["per_object"].items()},
            }
            rows.append(row)
            tag = "_".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in cond.items()) or "all"
            for k in ("add_mean", "add_recall_0.1d", "rep_recall_5px"):
                self.log(f"test/{tag}/{k}", row[k], add_dataloader_idx=False)
            metric.reset()
        self.test_summary = {"per_condition": rows, "symmetric": sorted(o.label for o in self.objects.values() if o.symmetric)}

    # ------------------------------------------------------- stages: init, freeze
    #: ``model.init_from`` keys -> the state-dict prefixes they load (``depth``: the backbone
    #: and the depth network of a depth stage)
    INIT_PREFIXES = {"depth": ("extractor.backbone.", "extractor.depth_net."), "extractor": ("extractor.",), "head": ("head.",)}

    def init_parts(self, states: Mapping[str, Mapping[str, torch.Tensor]], sources: Mapping[str, str] | None = None) -> dict[str, int]:
        """Initialise parts from other runs' checkpoints' state dicts (``model.init_from``).

        Args:
            states: ``{"depth" | "extractor" | "head": state_dict}``; sources: names for errors.

        Returns:
            ``{key: tensors loaded}``. A key this module lacks, or a checkpoint with no tensor
            of that part, or one whose shapes differ, raises ``ValueError`` naming it.
        """
        own = self.state_dict()
        loaded = {}
        for key, state in states.items():
            if key not in self.INIT_PREFIXES:
                raise ValueError(f"model.init_from.{key}: unknown part; expected one of {sorted(self.INIT_PREFIXES)}")
            src = (sources or {}).get(key, key)
            prefixes = self.INIT_PREFIXES[key]
            mine = [k for k in own if k.startswith(prefixes)]
            if not mine:
                raise ValueError(f"model.init_from.{key}={src}: this model has no {key} part ({type(self).__name__})")
            take = {k: v for k, v in state.items() if k.startswith(prefixes)}
            missing = [k for k in mine if k not in take]
            if not take or missing:
                raise ValueError(f"model.init_from.{key}={src}: the checkpoint lacks {len(missing)} of the {len(mine)} tensors of "
                                 f"the {key} part (e.g. {missing[:3]}); was it written by a model with the same {key}?")
            bad = [f"{k}: {tuple(take[k].shape)} vs {tuple(own[k].shape)}" for k in mine if take[k].shape != own[k].shape]
            if bad:
                raise ValueError(f"model.init_from.{key}={src}: shapes differ (checkpoint vs config): {bad[:3]}")
            with torch.no_grad():
                for k in mine:
                    own[k].copy_(take[k])
            loaded[key] = len(mine)
        return loaded

    def _part(self, name: str, option: str) -> nn.Module:
        try:
            return self.get_submodule(name)
        except AttributeError:
            children = sorted(n for n, _ in self.named_children())
            raise ValueError(f"{option}: no part {name!r} in {type(self).__name__} (its parts: {children}, and their children)") from None

    def freeze(self, names: list[str] | tuple[str, ...]) -> None:
        """Stop training the named submodules (``model.freeze``: e.g. ``[extractor.backbone, head]``);
        frozen parts also stay in eval mode (their BatchNorm statistics are kept). Also checks
        ``model.bn_eval`` and ``model.lr_scales`` against the parts (called once they exist)."""
        self._frozen = []
        for name in names:
            part = self._part(name, "model.freeze")
            part.requires_grad_(False)
            self._frozen.append(part)
        self._bn_eval = [m for name in self.bn_eval_names for m in self._part(name, "model.bn_eval").modules()
                         if isinstance(m, nn.modules.batchnorm._BatchNorm)]
        for name in self.lr_scales:
            self._part(name, "model.lr_scales")

    def train(self, mode: bool = True):
        super().train(mode)
        for part in getattr(self, "_frozen", []):
            part.eval()
        for bn in getattr(self, "_bn_eval", []):
            bn.eval()
        return self

    # --------------------------------------------------------------- checkpoints
    def parts(self) -> dict[str, str]:
        """What this module is made of (class names), recorded in every checkpoint."""
        out = {"model": type(self).__name__}
        for name in ("extractor", "head"):
            part = getattr(self, name, None)
            if part is not None:
                out[name] = type(part).__name__
                out |= getattr(part, "checkpoint_options", dict)()  # options that change what the weights mean, not their shapes
        return out

    def saved_parts(self, saved: Mapping[str, str]) -> dict[str, str]:
        """A checkpoint's ``dgecn_parts`` with the options it predates filled in with what they
        meant then (each part's ``legacy_checkpoint_options``)."""
        legacy: dict[str, str] = {}
        for name in ("extractor", "head"):
            part = getattr(self, name, None)
            if part is not None and saved.get(name) == type(part).__name__:
                legacy |= getattr(part, "legacy_checkpoint_options", {})
        return {**legacy, **saved}

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["dgecn_parts"] = self.parts()
        # a resumed fit continues the curve: metrics.json's val history and val/elapsed_s's clock
        elapsed = time.perf_counter() - self._fit_start if self._fit_start is not None else self._elapsed_before
        checkpoint["dgecn_fit"] = {"val_history": [dict(r) for r in self.val_history], "elapsed_s": float(elapsed)}

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        saved, built = checkpoint.get("dgecn_parts"), self.parts()
        saved = None if saved is None else self.saved_parts(saved)
        if saved is not None and saved != built:
            differ = ", ".join(parts_differences(saved, built))
            raise ValueError(f"this checkpoint was written by {saved} but the config builds {built} ({differ}); "
                             "pass the same model=, extractor= and pnp= (and the options named) as the run that wrote it")
        fit = checkpoint.get("dgecn_fit")
        if fit is not None and getattr(self, "_trainer", None) is not None and self.trainer.state.fn == TrainerFn.FITTING:  # resuming, not testing a checkpoint
            self.val_history = [dict(r) for r in fit["val_history"]]
            self._elapsed_before = float(fit["elapsed_s"])
            if self._fit_start is not None:
                self._fit_start = time.perf_counter() - self._elapsed_before

    # ---------------------------------------------------------------- optimiser
    def param_groups(self) -> list[dict]:
        """The trainable parameters, one group per ``lr_scales`` factor (``lr_scale`` in each
        group; the longest matching submodule name decides a parameter's group)."""
        names = sorted(self.lr_scales, key=len, reverse=True)
        groups: dict[float, list[nn.Parameter]] = {}
        for pname, p in self.named_parameters():
            if not p.requires_grad:
                continue
            part = next((n for n in names if pname.startswith(n + ".")), None)
            groups.setdefault(self.lr_scales[part] if part else 1.0, []).append(p)
        return [{"params": ps, "lr_scale": f} for f, ps in groups.items()]

    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        if not params:
            return None
        if self.optimizer_factory is None:
            raise ValueError(f"model.optimizer is not set: {type(self).__name__} needs a (partial) optimizer to train")
        opt = self.optimizer_factory(params=self.param_groups())
        for group in opt.param_groups:  # each group's LR = the optimiser's x its factor, before the scheduler reads them
            group["lr"] *= group.pop("lr_scale")
        if self.scheduler_factory is None:
            return opt
        if self.scheduler_interval == "step":  # a per-step schedule is told the run's length
            scheduler = self.scheduler_factory(optimizer=opt, total_steps=int(self.trainer.estimated_stepping_batches))
        else:
            scheduler = self.scheduler_factory(optimizer=opt)
        sched = {"scheduler": scheduler, "interval": self.scheduler_interval}
        return {"optimizer": opt, "lr_scheduler": sched}
