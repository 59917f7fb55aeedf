"""What a resumed run needs beyond the weights and the loops: the RNG states, the training
loader's position in its epoch and the CSV log's length, saved in every checkpoint and put
back on resume."""

from __future__ import annotations

import random
from typing import Any

import numpy as np
import torch
from lightning import Callback, LightningModule, Trainer

__all__ = ["ResumeState"]


class ResumeState(Callback):
    """Python's, NumPy's and torch's (CPU, and CUDA when used) global RNG states, and the
    training loader's ``state_dict()`` (``datamodules.resumable.ResumableDataLoader``: the
    epoch and the batches it has served) go into every checkpoint; on resume both are restored
    at ``on_train_start``, after the sanity check and before the next batch is drawn, where the
    interrupted run stood (a mid-epoch restart calls no ``on_train_epoch_start``). A run killed
    mid-epoch then continues with the batches and the augmentation an uninterrupted run would
    have drawn (``trainer.deterministic=true`` for the kernels).

    Lightning's own stateful-loader restore does not reach the loader here: the LR schedule
    asks for ``trainer.estimated_stepping_batches``, which builds the loader before the loops'
    state is loaded, and the loader is not rebuilt after that.

    With ``logger=csv`` (``callbacks.csv_logger.ResumableCSVLogger``) the checkpoint also
    records how many rows ``metrics.csv`` had when it was saved, and a resumed run cuts the file
    back to them: it keeps the interrupted run's curve up to the checkpoint, and the rows
    logged after it are not there twice.
    """

    def __init__(self) -> None:
        self._pending: dict[str, Any] | None = None
        self._trainer: Trainer | None = None

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        self._trainer = trainer

    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain numbers only, so that ``torch.load(weights_only=True)`` reads the checkpoint."""
        version, internal, gauss = random.getstate()
        name, keys, pos, has_gauss, cached = np.random.get_state()
        state = {
            "python": {"version": int(version), "internal": torch.tensor(internal, dtype=torch.int64), "gauss": gauss},
            "numpy": {"name": str(name), "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos), "has_gauss": int(has_gauss), "cached": float(cached)},
            "torch": torch.get_rng_state(),
        }
        if torch.cuda.is_available() and torch.cuda.is_initialized():
            state["cuda"] = torch.cuda.get_rng_state_all()
        loader = getattr(self._trainer, "train_dataloader", None) if self._trainer is not None else None
        if hasattr(loader, "state_dict"):
            state["train_loader"] = loader.state_dict()
        csv_rows = self._csv_loggers()
        if csv_rows:
            state["csv_rows"] = [int(lg.rows_written()) for lg in csv_rows]
        return state

    def _csv_loggers(self) -> list:
        """The trainer's ``ResumableCSVLogger``s, on the rank that writes them."""
        from .csv_logger import ResumableCSVLogger

        t = self._trainer
        if t is None or not t.is_global_zero:
            return []
        return [lg for lg in t.loggers if isinstance(lg, ResumableCSVLogger)]

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._pending = dict(state_dict)

    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self._pending is None:
            return
        s, self._pending = self._pending, None
        py, npy = s["python"], s["numpy"]
        random.setstate((py["version"], tuple(int(v) for v in py["internal"].tolist()), py["gauss"]))
        np.random.set_state((npy["name"], npy["keys"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"], npy["cached"]))
        torch.set_rng_state(s["torch"])
        if "cuda" in s and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(s["cuda"])
        loader = trainer.train_dataloader
        if "train_loader" in s and hasattr(loader, "load_state_dict"):
            loader.load_state_dict(s["train_loader"])
        for lg, rows in zip(self._csv_loggers(), s.get("csv_rows", [])):
            lg.truncate(int(rows))
