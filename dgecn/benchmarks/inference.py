"""Throughput of the full pipeline, image to poses, on CPU (or the given device).

    python -m dgecn.benchmarks.inference [--ckpt CKPT] [--pnp dgpnp] [--batches 6] [--json PATH] [overrides ...]

Builds ``model=dgecn extractor=dgecn pnp=<pnp>`` and the test split of ``data=synth`` (the
defaults; any further Hydra override is passed on) from the config, as ``train.py`` does, loads
``--ckpt`` if given (an untrained network finds few or no instances, so its RoI rate means
little), and times ``DGECN.predict_instances`` (segmentation -> instances -> RoI network ->
correspondences -> PnP head) in eval mode without gradients over ``--batches`` test batches
after one warm-up batch. Reports images/s and RoIs/s (instances found and posed per second)
and the thread count.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from .common import build_model, compose_train, configure_program, write_json

__all__ = ["main", "measure"]


def measure(model, batches: list[dict]) -> dict[str, float]:
    """``{"images", "rois", "seconds", "images_per_s", "rois_per_s"}`` over ``batches`` (the
    first one is a warm-up, not counted)."""
    model.eval()
    with torch.no_grad():
        model.predict_instances(batches[0])
        images = rois = 0
        start = time.perf_counter()
        for b in batches[1:]:
            _, r = model.predict_instances(b)
            images += b["rgb"].shape[0]
            rois += int(r["obj_id"].numel())
        dt = time.perf_counter() - start
    return {"images": images, "rois": rois, "seconds": dt, "images_per_s": images / dt, "rois_per_s": rois / dt}


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", help="a checkpoint of model=dgecn (state_dict loaded strictly)")
    p.add_argument("--pnp", default="dgpnp", help="pnp config (default dgpnp)")
    p.add_argument("--batches", type=int, default=6, help="timed test batches (after one warm-up)")
    p.add_argument("--json", type=Path, help="also write the figures here")
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. data.batch_size=8 model.test_instances=gt")
    a = p.parse_args(argv)
    cfg = compose_train(["model=dgecn", "extractor=dgecn", f"pnp={a.pnp}", *a.overrides])
    dm, model = build_model(cfg, "test", a.ckpt)
    loader = dm.test_dataloader()
    loader = loader[0] if isinstance(loader, list) else loader
    batches = []
    for b in loader:
        batches.append(b)
        if len(batches) > a.batches:
            break
    r = measure(model, batches)
    r |= {"threads": torch.get_num_threads(), "batch_size": int(cfg.data.batch_size), "pnp": a.pnp, "ckpt": a.ckpt,
          "test_instances": cfg.model.test_instances}
    print(f"DGECN inference ({r['threads']} threads, batch {r['batch_size']}, pnp={a.pnp}, instances={r['test_instances']}): "
          f"{r['images_per_s']:.2f} images/s, {r['rois_per_s']:.2f} RoIs/s ({r['images']} images, {r['rois']} RoIs in {r['seconds']:.1f} s)")
    write_json(a.json, r)
    return r


if __name__ == "__main__":
    configure_program()
    main()
