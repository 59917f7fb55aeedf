"""Per-instance inference latency of every PnP head on the sphere test data.

    python -m dgecn.benchmarks.pnp_latency [--json PATH] [--heads dgpnp,ransac_epnp ...]

For each head (built from ``conf/pnp/<head>.yaml``, untrained weights are fine for timing) it
times batch 1 (the median over ``--instances`` single-instance calls) and batch 64 (the median
over ``--repeats`` calls on the same 64 instances, divided by 64), in one process, on the same
data, in eval mode without gradients, after a warm-up that is not counted. The ratio column is
``ransac_epnp``'s time divided by the head's (> 1 = faster than RANSAC-EPnP). For the learned
heads it also times one training step at batch 32 (forward, L_p with the rotation term,
backward, AdamW step; the median of ``--repeats``).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from dgecn.extractors.base import Correspondences

from .common import compose_train, configure_program, write_json

__all__ = ["HEADS", "build_head", "sphere_test_batch", "time_head", "main"]

HEADS = ["ransac_epnp", "oracle", "cluster", "bpnp", "pointnet", "patch", "dgpnp"]


def build_head(name: str) -> torch.nn.Module:
    """Instantiate ``conf/pnp/<name>.yaml`` through the train config (so interpolations resolve)."""
    from hydra.utils import instantiate

    return instantiate(compose_train([f"pnp={name}", "data=sphere", "model=pnp_stage", "extractor=simulated"]).pnp).eval()


def sphere_test_batch(n: int, sigma: float, outlier_ratio: float, with_gt: bool = False):
    """``n`` test samples of ``data=sphere`` at one condition, built from the config as
    ``train.py`` builds its data (``dgecn`` never imports ``datamodules``): their
    ``Correspondences`` (and ``R_gt``, ``t_gt`` with ``with_gt``)."""
    from hydra.utils import instantiate

    cfg = compose_train(["data=sphere", f"data.num_test={n}", f"data.batch_size={n}", f"data.test_sigmas=[{sigma}]",
                    f"data.test_outlier_ratio={outlier_ratio}"])
    dm = instantiate(cfg.data)
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()[0]))
    return (batch["corr"], batch["R_gt"], batch["t_gt"]) if with_gt else batch["corr"]


def _slice(corr: Correspondences, i: int, j: int) -> Correspondences:
    from dataclasses import fields

    return Correspondences(**{f.name: (v[i:j] if isinstance(v := getattr(corr, f.name), torch.Tensor) else v) for f in fields(Correspondences)})


@torch.no_grad()
def time_head(head: torch.nn.Module, corr: Correspondences, instances: int = 16, repeats: int = 5) -> dict[str, float]:
    """``{"batch1_ms": ..., "batch64_ms_per_instance": ...}`` (medians, warm-up excluded)."""
    n = corr.num_instances
    head(_slice(corr, 0, 1))  # warm-up
    head(corr)
    one = []
    for i in range(min(instances, n)):
        c = _slice(corr, i, i + 1)
        t0 = time.perf_counter()
        head(c)
        one.append(time.perf_counter() - t0)
    full = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        head(corr)
        full.append(time.perf_counter() - t0)
    return {"batch1_ms": 1000 * statistics.median(one), "batch64_ms_per_instance": 1000 * statistics.median(full) / n}


def time_train_step(head: torch.nn.Module, corr: Correspondences, R_gt: torch.Tensor, t_gt: torch.Tensor, points: torch.Tensor, repeats: int = 5) -> float:
    """Median seconds of one training step of ``head`` on ``corr`` (warm-up excluded)."""
    from dgecn.losses import point_matching_loss

    head.train()
    opt = torch.optim.AdamW([p for p in head.parameters() if p.requires_grad], lr=1e-4)
    pts = points.expand(corr.num_instances, -1, -1)

    def step() -> None:
        est = head(corr)
        loss = point_matching_loss(est.R, est.t, R_gt, t_gt, pts).mean() + point_matching_loss(est.R, t_gt, R_gt, t_gt, pts).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    step()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    head.eval()
    return statistics.median(times)


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", type=Path, help="also write the figures here")
    p.add_argument("--heads", default=",".join(HEADS), help="comma-separated pnp config names")
    p.add_argument("--sigma", type=float, default=9.0, help="noise of the test data (px)")
    p.add_argument("--outlier-ratio", type=float, default=0.3)
    p.add_argument("--instances", type=int, default=16, help="single-instance calls timed for batch 1")
    p.add_argument("--repeats", type=int, default=5, help="batch-64 calls timed")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    heads = [h.strip() for h in a.heads.split(",") if h.strip()]
    if "ransac_epnp" not in heads:
        heads.insert(0, "ransac_epnp")  # the reference of the ratio column
    corr, R_gt, t_gt = sphere_test_batch(64, a.sigma, a.outlier_ratio, with_gt=True)
    train_corr = _slice(corr, 0, 32)
    points = corr.x3d[0, :, 0]  # the keypoints
    results = {}
    for name in heads:
        head = build_head(name)
        results[name] = time_head(head, corr, a.instances, a.repeats)
        if any(p.requires_grad for p in head.parameters()):
            results[name]["train_step_batch32_s"] = time_train_step(head, train_corr, R_gt[:32], t_gt[:32], points, a.repeats)
    ref = results["ransac_epnp"]
    for r in results.values():
        r["speedup_batch1"] = ref["batch1_ms"] / r["batch1_ms"]
        r["speedup_batch64"] = ref["batch64_ms_per_instance"] / r["batch64_ms_per_instance"]
    print(
        f"PnP latency on sphere test data (sigma={a.sigma:g} px, {a.outlier_ratio:.0%} outliers, "
        f"{corr.num_groups}x{corr.num_hypotheses} hypotheses, {torch.get_num_threads()} threads)"
    )
    print("| head | batch 1 (ms) | batch 64 (ms / instance) | x RANSAC-EPnP (batch 1) | x RANSAC-EPnP (batch 64) | train step, batch 32 (s) |")
    print("|---|---|---|---|---|---|")
    for name, r in results.items():
        step = f"{r['train_step_batch32_s']:.3f}" if "train_step_batch32_s" in r else "–"
        print(
            f"| {name} | {r['batch1_ms']:.2f} | {r['batch64_ms_per_instance']:.2f} | "
            f"{r['speedup_batch1']:.2f} | {r['speedup_batch64']:.2f} | {step} |"
        )
    import os

    payload = {"threads": torch.get_num_threads(), "sigma": a.sigma, "outlier_ratio": a.outlier_ratio, "load_avg": list(os.getloadavg()), "heads": results}
    write_json(a.json, payload)
    return payload


if __name__ == "__main__":
    configure_program()
    main()
