"""What the benchmark scripts share: the project's config, and writing their figures."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["CONF_DIR", "compose_train", "write_json"]

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


def compose_train(overrides: list[str]):
    """The composed ``conf/train.yaml`` with ``overrides`` (as ``train.py`` would see it)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("train", overrides=overrides)


def write_json(path: Path | None, payload: dict) -> None:
    """Write ``payload`` to ``path`` (creating its folder) and say so; nothing when ``path`` is None."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2))
    print(f"wrote {path}")
