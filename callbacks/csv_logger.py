"""``logger=csv``: Lightning's CSV logger, made to survive a resumed run.

Lightning's ``CSVLogger`` deletes ``metrics.csv`` when its directory is not empty, so a run
resumed into its own directory (``ckpt_path=last``) kept only the rows logged after the restart
and the curve of everything before it was gone. ``ResumableCSVLogger`` keeps the file, and with
``callbacks.ResumeState`` (which records in every checkpoint how many rows were written when it
was saved) cuts it back to those rows on resume: the rows the interrupted run wrote after its
last checkpoint are logged again by the resumed run, so they would otherwise appear twice.
"""

from __future__ import annotations

import csv

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter

__all__ = ["ResumableCSVLogger"]


class _KeepingExperimentWriter(ExperimentWriter):
    """Appends to an existing ``metrics.csv`` (its header gives the known columns) instead of deleting it."""

    def _check_log_dir_exists(self) -> None:
        if self._fs.isfile(self.metrics_file_path):
            with self._fs.open(self.metrics_file_path, "r", newline="") as f:
                header = next(csv.reader(f), [])
            self.metrics_keys = list(header)

    def rows(self) -> int:
        """Rows in ``metrics.csv`` after writing out the buffered ones (0 without a file)."""
        self.save()
        if not self._fs.isfile(self.metrics_file_path):
            return 0
        with self._fs.open(self.metrics_file_path, "r", newline="") as f:
            return sum(1 for _ in csv.DictReader(f))

    def truncate(self, rows: int) -> None:
        """Keep the first ``rows`` rows of ``metrics.csv`` (and drop any still buffered)."""
        self.metrics = []
        if not self._fs.isfile(self.metrics_file_path):
            return
        with self._fs.open(self.metrics_file_path, "r", newline="") as f:
            reader = csv.DictReader(f)
            header, kept = list(reader.fieldnames or []), [r for _, r in zip(range(rows), reader)]
        with self._fs.open(self.metrics_file_path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=header)
            writer.writeheader()
            writer.writerows(kept)
        self.metrics_keys = header


class ResumableCSVLogger(CSVLogger):
    """``lightning.pytorch.loggers.CSVLogger`` (same arguments and files) that keeps the
    ``metrics.csv`` of the run it resumes: ``rows_written()`` is what ``ResumeState`` stores in
    a checkpoint, ``truncate(rows)`` what it calls on resume."""

    @property
    @rank_zero_experiment
    def experiment(self) -> _KeepingExperimentWriter:
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = _KeepingExperimentWriter(log_dir=self.log_dir)
        return self._experiment

    def rows_written(self) -> int:
        """Flush, then the number of data rows in ``metrics.csv``."""
        return self.experiment.rows()

    def truncate(self, rows: int) -> None:
        """Cut ``metrics.csv`` back to its first ``rows`` data rows."""
        self.experiment.truncate(rows)
