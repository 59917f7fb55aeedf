"""PVNet's RANSAC voting: line intersections and keypoint hypotheses from a vector field."""

import torch

from dgecn.extractors.voting import line_intersections, ransac_voting


def test_line_intersections_and_parallel_lines():
    p1, d1 = torch.tensor([[0.0, 0.0], [0.0, 0.0]]), torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    p2, d2 = torch.tensor([[4.0, 0.0], [0.0, 1.0]]), torch.tensor([[-1.0, 1.0], [2.0, 0.0]])
    x, ok = line_intersections(p1, d1, p2, d2)
    assert ok.tolist() == [True, False]
    assert torch.allclose(x[0], torch.tensor([2.0, 2.0]))


def _field(keypoints, noise_fraction=0.0, seed=0):
    """A 16 x 16 grid, a disk mask, unit vectors to each keypoint (a fraction replaced by random ones)."""
    g = torch.Generator().manual_seed(seed)
    u = torch.arange(16.0)
    pts = torch.stack(torch.meshgrid(u, u, indexing="xy"), -1).reshape(1, -1, 2)
    valid = ((pts[0] - 7.5).norm(dim=-1) < 6)[None]
    vec = keypoints.view(1, -1, 1, 2) - pts[:, None]
    rnd = torch.rand(vec.shape[:3], generator=g) < noise_fraction
    vec = torch.where(rnd[..., None], torch.randn(vec.shape, generator=g), vec)
    return pts, vec, valid


def test_an_exact_field_votes_every_hypothesis_onto_the_keypoint():
    kps = torch.tensor([[3.2, 12.7], [20.0, -4.0]])  # inside and outside the RoI
    pts, vec, valid = _field(kps)
    hyp, ratio, ok = ransac_voting(pts, vec, valid, num_hypotheses=32, generator=torch.Generator().manual_seed(1))
    assert hyp.shape == (1, 2, 32, 2) and ok.float().mean() > 0.9
    assert torch.allclose(hyp[ok], kps[None, :, None].expand(1, 2, 32, 2)[ok], atol=1e-3)
    assert (ratio[ok] > 0.95).all()  # the pixel on the keypoint itself has no direction


def test_outlier_vectors_lower_the_ratio_of_wrong_hypotheses_and_gradients_reach_the_field():
    kps = torch.tensor([[5.0, 9.0]])
    pts, vec, valid = _field(kps, noise_fraction=0.3)
    vec.requires_grad_(True)
    hyp, ratio, ok = ransac_voting(pts, vec, valid, num_hypotheses=64, generator=torch.Generator().manual_seed(2))
    err = (hyp - kps.view(1, 1, 1, 2)).norm(dim=-1)
    good, bad = ok & (err < 0.01), ok & (err > 1.0)
    assert good.sum() >= 20 and bad.sum() >= 10  # both kinds drawn (0.7^2 of the pairs are clean)
    assert ratio[good].min() > ratio[bad].max()  # the clean intersections win the vote
    best = ratio.flatten().argmax()
    assert err.flatten()[best] < 0.01
    (hyp * ok[..., None]).sum().backward()
    assert vec.grad is not None and vec.grad.abs().sum() > 0


def test_an_instance_with_one_mask_pixel_has_no_hypothesis():
    pts, vec, valid = _field(torch.tensor([[5.0, 9.0]]))
    one = torch.zeros_like(valid)
    one[0, 40] = True
    _, ratio, ok = ransac_voting(pts, vec, one, num_hypotheses=8)
    assert not ok.any() and (ratio == 0).all()
