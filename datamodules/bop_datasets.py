"""Facts about the BOP datasets we evaluate on: object ids, names, the symmetric set for ADD-S."""

from __future__ import annotations

from dataclasses import dataclass

from .synth.objects import OBJECT_NAMES

__all__ = ["BOPDatasetInfo", "DATASETS", "get_dataset_info"]


@dataclass(frozen=True)
class BOPDatasetInfo:
    name: str
    obj_ids: tuple[int, ...]
    names: dict[int, str]
    symmetric: frozenset[int]
    test_split: str = "test"


_LMO_NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}
_YCBV_NAMES = {
    1: "002_master_chef_can", 2: "003_cracker_box", 3: "004_sugar_box", 4: "005_tomato_soup_can",
    5: "006_mustard_bottle", 6: "007_tuna_fish_can", 7: "008_pudding_box", 8: "009_gelatin_box",
    9: "010_potted_meat_can", 10: "011_banana", 11: "019_pitcher_base", 12: "021_bleach_cleanser",
    13: "024_bowl", 14: "025_mug", 15: "035_power_drill", 16: "036_wood_block", 17: "037_scissors",
    18: "040_large_marker", 19: "051_large_clamp", 20: "052_extra_large_clamp", 21: "061_foam_brick",
}

_SYNTH_NAMES = dict(enumerate(OBJECT_NAMES, start=1))  # obj_id = 1 + index, as the generator writes them

DATASETS: dict[str, BOPDatasetInfo] = {
    # LM-O: the 8 annotated Linemod objects; eggbox and glue are evaluated with ADD-S
    "lmo": BOPDatasetInfo("lmo", tuple(_LMO_NAMES), _LMO_NAMES, frozenset({10, 11})),
    # YCB-V: PoseCNN's symmetric set (bowl, wood block, large and extra-large clamp, foam brick)
    "ycbv": BOPDatasetInfo("ycbv", tuple(_YCBV_NAMES), _YCBV_NAMES, frozenset({13, 16, 19, 20, 21})),
    # our synthetic set (datamodules/synth): brick (discrete) and cone (continuous) symmetries
    "synth": BOPDatasetInfo("synth", tuple(_SYNTH_NAMES), _SYNTH_NAMES, frozenset({3, 4})),
}


def get_dataset_info(name: str) -> BOPDatasetInfo:
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; expected one of {sorted(DATASETS)}")
    return DATASETS[name]
