import os
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("DGECN_ROOT", str(ROOT))
# two threads (CI's machine) unless the caller chose: `OMP_NUM_THREADS=1 pytest` must run the suite
# on one thread, since a test may not depend on the thread count a BLAS kernel takes
torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", 2)))


@pytest.fixture
def K64() -> torch.Tensor:
    return torch.tensor([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]], dtype=torch.float64)


def random_rotations(n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    from dgecn.geometry import quaternion_to_matrix

    g = torch.Generator().manual_seed(seed)
    return quaternion_to_matrix(torch.randn(n, 4, generator=g, dtype=dtype))


def fit_fixed_batch(head, batch: dict, steps: int, lr: float) -> tuple[float, float]:
    """Train ``head`` with Adam on one batch's pose loss (the cube keypoints); returns the
    loss before and after ``steps`` steps."""
    from datamodules.sphere import cube_keypoints
    from dgecn.losses import point_matching_loss

    kp = torch.as_tensor(cube_keypoints()).float()
    n = batch["corr"].num_instances
    opt = torch.optim.Adam(head.parameters(), lr=lr)

    def loss_fn():
        est = head(batch["corr"])
        return point_matching_loss(est.R, est.t, batch["R_gt"], batch["t_gt"], kp.expand(n, -1, -1)).mean()

    first = loss_fn().item()
    for _ in range(steps):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
    return first, loss.item()


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """The tiny generated synth dataset (one per test session)."""
    from .synth_fixture import tiny_synth_root

    return tiny_synth_root(tmp_path_factory)


@pytest.fixture(scope="module")
def dm(root):
    """A BOP datamodule on it (no augmentation, 2 neighbour views), set up for fitting."""
    from datamodules.bop import BOPDataModule

    dm = BOPDataModule(root=str(root), batch_size=2, augment=None, num_neighbours=2)
    dm.setup("fit")
    return dm


@pytest.fixture(scope="module")
def batch(dm):
    """Its first validation batch (2 images and their instances)."""
    return next(iter(dm.val_dataloader()))


@pytest.fixture
def copy(root, tmp_path):
    """A writable copy of it, for tests that corrupt files."""
    import shutil

    dst = tmp_path / "ds"
    shutil.copytree(root, dst)
    return dst
