"""Write the test split's pose estimates as a BOP results CSV in the run directory."""

from __future__ import annotations

import logging
from pathlib import Path

from lightning import Callback, LightningModule, Trainer

from datamodules.bop_io import BOPResult, save_bop_results

__all__ = ["BOPResultsWriter"]

log = logging.getLogger(__name__)


class BOPResultsWriter(Callback):
    """After ``trainer.test``, writes ``pl_module.test_results`` (``PoseModule`` collects one
    row per valid estimate of a BOP test image) to ``dirpath/filename`` in the BOP format
    (``scene_id,im_id,obj_id,score,R,t,time``, t in mm), which ``dgecn-evaluate-bop`` and the
    BOP toolkit read. Benchmarks without BOP images (the sphere) write nothing.
    """

    def __init__(self, dirpath: str, filename: str = "results.csv") -> None:
        if not filename.endswith(".csv"):
            raise ValueError(f"BOPResultsWriter.filename must end in .csv, got {filename!r}")
        self.path = Path(dirpath) / filename

    def on_test_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        rows = getattr(pl_module, "test_results", None)
        if not rows or not trainer.is_global_zero:
            return
        save_bop_results(self.path, [BOPResult(**r) for r in rows])
        log.info("BOP results: %d estimates -> %s", len(rows), self.path)
