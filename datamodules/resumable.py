"""A training loader that a checkpoint can resume mid-epoch, batch for batch.

``EpochShuffleSampler``: the order of epoch ``e`` is a permutation drawn from its own generator
seeded with ``(seed, e)``, not from the global RNG, so it is a pure function of the seed and
the epoch (Lightning calls ``set_epoch`` before each epoch). ``ResumableDataLoader`` counts the
batches it has handed out in the current epoch; ``callbacks.ResumeState`` saves its
``state_dict()`` in every checkpoint (with the RNG states) and, on resume, its
``load_state_dict()`` makes the epoch's iteration skip the batches already trained on. With
``trainer.deterministic=true`` a run killed mid-epoch and resumed ends with the weights and
metrics of an uninterrupted one.

Limits: with ``num_workers > 0`` the per-item augmentation draws from the workers' seeds, which
a resume does not reproduce; under DDP Lightning wraps the sampler in its distributed sampler
and the skip is not applied (the resumed epoch starts over).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler

__all__ = ["EpochShuffleSampler", "ResumableDataLoader"]


class EpochShuffleSampler(Sampler[int]):
    """Indices ``0..n-1``, shuffled per epoch from ``(seed, epoch)`` (or in order); the first
    ``skip`` of the next epoch iteration are left out once (a resumed epoch)."""

    def __init__(self, n: int, seed: int, shuffle: bool = True) -> None:
        self.n, self.seed, self.shuffle = int(n), int(seed), bool(shuffle)
        self.epoch, self.skip = 0, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def order(self, epoch: int) -> list[int]:
        """The full order of ``epoch``."""
        if not self.shuffle:
            return list(range(self.n))
        g = torch.Generator()
        g.manual_seed((self.seed * 1_000_003 + epoch) % (2**63 - 1))
        return torch.randperm(self.n, generator=g).tolist()

    def __iter__(self) -> Iterator[int]:
        skip, self.skip = self.skip, 0
        return iter(self.order(self.epoch)[skip:])

    def __len__(self) -> int:
        return self.n


class ResumableDataLoader(DataLoader):
    """A ``DataLoader`` on an ``EpochShuffleSampler`` whose position in the epoch is part of the
    checkpoint (Lightning's stateful-loader interface: ``state_dict`` / ``load_state_dict``)."""

    def __init__(self, dataset: Any, *, sampler: EpochShuffleSampler, **kwargs: Any) -> None:
        super().__init__(dataset, sampler=sampler, **kwargs)
        self.batches_served = 0

    def __iter__(self) -> Iterator[Any]:
        sampler = self.sampler
        resumable = isinstance(sampler, EpochShuffleSampler)
        self.batches_served = sampler.skip // self.batch_size if resumable and self.batch_size else 0
        for batch in super().__iter__():
            self.batches_served += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        epoch = self.sampler.epoch if isinstance(self.sampler, EpochShuffleSampler) else 0
        return {"epoch": epoch, "batches_served": int(self.batches_served)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if not isinstance(self.sampler, EpochShuffleSampler):  # replaced (DDP): the epoch starts over
            return
        served = int(state["batches_served"])
        if served >= len(self):  # saved at the end of an epoch: the next one starts whole
            served = 0
        self.sampler.set_epoch(state["epoch"])
        self.sampler.skip = served * int(self.batch_size or 1)
        self.batches_served = served
