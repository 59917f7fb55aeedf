"""What the benchmark scripts share: the project's config, and writing their figures."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["CONF_DIR", "build_model", "compose_train", "configure_program", "write_json"]

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def compose_train(overrides: list[str]):
    """The composed ``conf/train.yaml`` with ``overrides`` (as ``train.py`` would see it)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("train", overrides=overrides)


def configure_program(argv: Sequence[str] | None = None) -> bool:
    """Apply ``conf/runtime``'s process settings (the C allocator) to a benchmark run as a program,
    as train.py / eval.py / predict.py apply them: the composed default with the command line's
    (``argv``, else ``sys.argv[1:]``) ``runtime.*`` overrides, so ``runtime.malloc=system`` keeps
    glibc's defaults. Each benchmark's ``__main__`` calls it before ``main()``; a test calling
    ``main()`` keeps its process's own. Returns whether the allocator changed. Without it
    (before 2026-12-24) the benchmarks ran on glibc's defaults: keypoint_hypotheses on 4 batches
    took 1.4-1.8x the wall time, 40 s of it in the kernel's page faults (the log)."""
    from dgecn.run import configure_runtime

    args = sys.argv[1:] if argv is None else argv
    return configure_runtime(compose_train([a for a in args if a.startswith("runtime.")]))


def build_model(cfg, stage: str, ckpt: str | None = None):
    """``(datamodule, model)`` of the composed ``cfg`` as ``train.py`` builds them: the data
    prepared and set up for ``stage`` (``"fit"`` / ``"test"``), the model for its objects, with
    ``ckpt``'s weights (a checkpoint of another extractor or head: an error naming both; a
    missing file: an error naming ``--ckpt``) or else the pretrained backbone's."""
    from hydra.utils import instantiate

    from dgecn.run import load_backbone_weights, load_weights_file

    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup(stage)
    model = instantiate(cfg.model, _partial_=True)(objects=dm.objects)
    if ckpt:
        state = load_weights_file(ckpt, "--ckpt")
        model.on_load_checkpoint(state)
        model.load_state_dict(state.get("state_dict", state))
    else:
        load_backbone_weights(model)
    return dm, model


def write_json(path: Path | None, payload: dict) -> None:
    """Write ``payload`` to ``path`` (creating its folder) and say so; nothing when ``path`` is None."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))
    print(f"wrote {path}")
