import os
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("DGECN_ROOT", str(ROOT))
torch.set_num_threads(2)


@pytest.fixture
def K64() -> torch.Tensor:
    return torch.tensor([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]], dtype=torch.float64)


def random_rotations(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    from dgecn.geometry import quaternion_to_matrix

    g = torch.Generator().manual_seed(seed)
    return quaternion_to_matrix(torch.randn(n, 4, generator=g, dtype=dtype))
