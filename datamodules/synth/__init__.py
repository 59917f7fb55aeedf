"""The built-in synthetic BOP dataset: procedural objects, scenes, and their renderer-driven generator."""

from .generate import SynthParams, dataset_dir, ensure_dataset, generate
from .objects import OBJECT_NAMES, SynthObject, make_objects

__all__ = ["OBJECT_NAMES", "SynthObject", "SynthParams", "dataset_dir", "ensure_dataset", "generate", "make_objects"]
