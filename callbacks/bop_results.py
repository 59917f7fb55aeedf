"""Write the test split's pose estimates as a BOP results CSV in the run directory, and score
that file with the BOP evaluator (BOP19 average recalls, AR_VSD where the split has depth)."""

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

    With ``evaluate`` (default) the file is then scored by ``dgecn-evaluate-bop``'s own code
    against the datamodule's root, test split and targets, and its BOP19 scores (``ar_mssd``,
    ``ar_mspd``, ``ar_vsd`` where the test split has depth images, ``ar``; percent) go into
    ``metrics.json`` as the ``bop19`` block (``mean`` and ``per_object``): the same numbers
    ``dgecn-evaluate-bop --root ROOT --results results.csv`` prints. ``vsd``: ``None`` = when
    the split has depth images, ``false`` = never.
    """

    def __init__(self, dirpath: str, filename: str = "results.csv", evaluate: bool = True, vsd: bool | None = None) -> None:
        if not filename.endswith(".csv"):
            raise ValueError(f"BOPResultsWriter.filename must end in .csv, got {filename!r}")
        self.path = Path(dirpath) / filename
        self.evaluate, self.vsd = bool(evaluate), vsd

    def on_test_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        rows = getattr(pl_module, "test_results", None)
        if rows is None or not trainer.is_global_zero:
            return
        if not rows and not hasattr(trainer.datamodule, "test_split"):  # not a BOP benchmark (the sphere)
            return
        # a BOP test with no estimate at all still writes its (header-only) file: every target failed
        save_bop_results(self.path, [BOPResult(**r) for r in rows])
        log.info("BOP results: %d estimates -> %s", len(rows), self.path)
        if self.evaluate:
            self._score(trainer, pl_module)

    def _score(self, trainer: Trainer, pl_module: LightningModule) -> None:
        dm = trainer.datamodule
        root, split = getattr(dm, "root", None), getattr(dm, "test_split", None)
        targets = getattr(dm, "keyframes", None) or getattr(dm, "targets", None)
        if root is None or split is None or not targets:
            log.info("BOP results: no test targets file (data.targets / data.keyframes), so no BOP19 scores in metrics.json")
            return
        from datamodules.evaluate_bop import evaluate_bop_results

        tpath = Path(targets) if Path(targets).is_absolute() else Path(root) / targets
        summary = evaluate_bop_results(root, self.path, targets=tpath, split=split, vsd=self.vsd)
        keys = ("ar_mssd", "ar_mspd", "ar_vsd", "ar")
        block = {"mean": {k: summary["mean"][k] for k in keys if k in summary["mean"]},
                 "per_object": {summary["names"].get(o, o): {k: row[k] for k in keys if k in row} for o, row in summary["per_object"].items()}}
        if isinstance(getattr(pl_module, "test_summary", None), dict):
            pl_module.test_summary["bop19"] = block
        log.info("BOP19 scores of %s: %s", self.path.name, ", ".join(f"{k} {v:.1f} %" for k, v in block["mean"].items()))
