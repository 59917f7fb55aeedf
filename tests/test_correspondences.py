import pytest
import torch

from dgecn.extractors import Correspondences


def make(n: int, g: int = 8, m: int = 5, f: int = 6) -> Correspondences:
    return Correspondences(
        x2d=torch.rand(n, g, m, 2) * 100,
        x3d=torch.rand(n, g, m, 3),
        weight=torch.ones(n, g, m),
        valid=torch.ones(n, g, m, dtype=torch.bool),
        K=torch.eye(3).expand(n, 3, 3).clone(),
        roi_center=torch.full((n, 2), 50.0),
        roi_scale=torch.full((n,), 100.0),
        obj_id=torch.ones(n, dtype=torch.long),
        feat=torch.zeros(n, g, m, f),
    )


def test_shape_contract_names_the_field():
    c = make(2)
    with pytest.raises(ValueError, match=r"Correspondences\.weight must have shape \(2, 8, 5\)"):
        Correspondences(**{**c.__dict__, "weight": torch.ones(2, 8)})
    with pytest.raises(ValueError, match=r"Correspondences\.roi_scale"):
        Correspondences(**{**c.__dict__, "roi_scale": torch.ones(2, 1)})
    with pytest.raises(ValueError, match=r"Correspondences\.feat"):
        Correspondences(**{**c.__dict__, "feat": torch.zeros(2, 8, 4, 6)})
    with pytest.raises(ValueError, match=r"Correspondences\.x2d must be \(N, G, M, 2\)"):
        Correspondences(**{**c.__dict__, "x2d": torch.zeros(2, 8, 5, 3)})


def test_stack_concatenates_instances_and_checks_site_resolution():
    a, b = make(2), make(3)
    s = Correspondences.stack([a, b])
    assert s.num_instances == 5 and s.num_groups == 8 and s.num_hypotheses == 5
    assert torch.equal(s.x2d[2:], b.x2d) and s.maps is None
    b.site_out_res = 128.0
    with pytest.raises(ValueError, match="site_out_res"):
        Correspondences.stack([a, b])
    with pytest.raises(ValueError, match="at least one"):
        Correspondences.stack([])


def test_normalized_x2d_is_relative_to_the_roi():
    c = make(1)
    c.x2d[0, 0, 0] = torch.tensor([100.0, 0.0])
    assert torch.allclose(c.normalized_x2d()[0, 0, 0], torch.tensor([0.5, -0.5]))
