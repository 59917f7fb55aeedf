"""A tiny generated synthetic BOP dataset shared by the data tests (one per test session)."""

from __future__ import annotations

from pathlib import Path

from datamodules.synth import SynthParams, generate

TINY_SYNTH = SynthParams(scenes=2, test_scenes=1, val_scenes=1, views=3, width=160, height=120, focal=180.0, num_objects=5, seed=3, clip_views=1, version=1)
# version 1 (the old seeding): the tolerances of the tests on it were set on these scenes
_CACHE: dict[str, Path] = {}


def tiny_synth_root(tmp_path_factory) -> Path:
    if "root" not in _CACHE:
        root = tmp_path_factory.mktemp("synth") / "ds"
        generate(root, TINY_SYNTH)
        _CACHE["root"] = root
    return _CACHE["root"]
