"""Frozen stages of a pretrained backbone (mmdetection's ``frozen_stages``): the stem and the
first stages keep their weights and their BatchNorm statistics, and the backward pass stops
before them. The early, high-resolution layers are the most expensive ones to train on CPU and
the most generic ones of an ImageNet backbone."""

from __future__ import annotations

import abc

from torch import nn

__all__ = ["FrozenStagesMixin"]


class FrozenStagesMixin(abc.ABC):
    """For an ``nn.Module`` backbone with a stem and four output stages (C2..C5).

    The backbone defines ``stages() -> [stem, stage1, stage2, stage3, stage4]``, each a list of
    modules, and calls ``freeze_stages(n)`` at the end of its ``__init__``:

    - ``n = -1``: nothing frozen (all trains);
    - ``n = 0``: the stem;
    - ``n = k`` (1..4): the stem and stages 1..k (stage k ends at the output of stride
      ``2 ** (k + 1)``).

    A frozen module has ``requires_grad=False`` and stays in eval mode when the module is put
    in training mode, so its BatchNorm layers keep their running statistics.
    """

    frozen_stages: int = -1

    @abc.abstractmethod
    def stages(self) -> list[list[nn.Module]]:
        """``[stem, stage 1, .., stage 4]``, each a list of the backbone's modules."""

    def frozen_modules(self) -> list[nn.Module]:
        """The modules ``frozen_stages`` freezes, stem first."""
        return [m for stage in self.stages()[: self.frozen_stages + 1] for m in stage]

    def freeze_stages(self, n: int) -> None:
        """Freeze the stem and the first ``n`` stages (see the class docstring)."""
        if not -1 <= int(n) <= 4:
            raise ValueError(f"extractor.backbone.frozen_stages must be in -1..4 (-1 = none, 0 = the stem, k = the stem + stages 1..k), got {n}")
        self.frozen_stages = int(n)
        for m in self.frozen_modules():
            m.requires_grad_(False)
        self.train(getattr(self, "training", True))

    def train(self, mode: bool = True):
        nn.Module.train(self, mode)
        for m in self.frozen_modules():
            m.eval()
        return self
