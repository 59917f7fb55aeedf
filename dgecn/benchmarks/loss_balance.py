"""Which loss term drives which part of the network, and does gradient clipping act?

    python -m dgecn.benchmarks.loss_balance [--ckpt CKPT] [--batches 3] [--no-pose] [--json PATH] [overrides ...]

The cheapest check of the composite loss L = l1 L_d + l2 L_s + l3 L_k + l4 L_p (paper eq. 3)
before a learning-rate or ``model.lambdas`` sweep: on a few training batches, at the
initialisation or from ``--ckpt``, it takes the gradient of every weighted term on its own
(``torch.autograd.grad``; nothing is stepped) and reports, per top-level part of the model
(``extractor.backbone``, ``extractor.depth_net``, ..., ``head.out``):

- each term's gradient norm there, and its share of the terms' norms on the parts that more
  than one term reaches (the backbone, the FPN): with AdamW, which scales every parameter by its
  own gradient's running size, a lambda changes the training only where terms share
  parameters, and there only through these shares;
- the cosine between two terms' gradients over the parameters both reach (negative: the terms
  pull the shared features apart);
- the norm of the whole loss's gradient (the sum of the terms' gradients, by linearity) against
  ``trainer.gradient_clip_val``: how often clipping would scale the step down.

The model is built as ``train.py`` builds it (``model=dgecn`` and any extractor / head / data
override, the pretrained backbone loaded, ``model.freeze`` applied). L_p is on from the first
batch (``model.pose_from_step`` is ignored) unless ``--no-pose``.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import nn

from .common import build_model, compose_train, configure_program, write_json

__all__ = ["main", "part_of", "term_gradients", "summarise"]

TERMS = ("depth", "seg", "kp", "pose", "roi_depth")


def part_of(name: str, depth: int = 2) -> str:
    """The part a parameter belongs to: the first ``depth`` components of its name
    (``extractor.backbone._blocks.1._bn0.weight`` -> ``extractor.backbone``)."""
    return ".".join(name.split(".")[:depth])


def term_gradients(model: nn.Module, batch: dict, lambdas: dict[str, float]) -> dict:
    """The gradients of each weighted term of ``model.training_losses(batch)``, per part.

    Args:
        model: a module with ``training_losses(batch) -> {"loss_<term>": scalar, ...}`` (DGECN).
        batch: a training batch; lambdas: the term weights (``model.lambdas``), a term with weight
            0 or without a gradient is left out.

    Returns:
        ``{"values": {term: float}, "norms": {term: {part: float}}, "loss_norm": float,
        "cosine": {"a|b": float}}``: the unweighted values, the weighted terms' gradient norms
        per part (parts a term does not reach are absent), the norm of the sum of the weighted
        terms' gradients over every trainable parameter, and the cosine of each pair of terms'
        gradients over the parameters both reach (absent where they share none).
    """
    found = model.training_losses(batch)
    named = [(n, p) for n, p in model.named_parameters() if p.requires_grad]
    params = [p for _, p in named]
    weighted = {t: lambdas[t] * found[f"loss_{t}"] for t in TERMS
                if f"loss_{t}" in found and lambdas.get(t, 0) > 0 and found[f"loss_{t}"].requires_grad}
    grads: dict[str, list[torch.Tensor | None]] = {}
    for i, (t, value) in enumerate(weighted.items()):
        grads[t] = list(torch.autograd.grad(value, params, retain_graph=i < len(weighted) - 1, allow_unused=True))
    norms: dict[str, dict[str, float]] = {}
    for t, gs in grads.items():
        sq: dict[str, float] = {}
        for (n, _), g in zip(named, gs):
            if g is not None and bool(g.any()):
                sq[part_of(n)] = sq.get(part_of(n), 0.0) + float(g.double().pow(2).sum())
        norms[t] = {k: math.sqrt(v) for k, v in sq.items()}
    total = 0.0
    for j in range(len(params)):
        gs = [grads[t][j] for t in grads if grads[t][j] is not None]
        if gs:
            total += float(torch.stack([g.double() for g in gs]).sum(0).pow(2).sum())
    cosine = {}
    for a, b in itertools.combinations(grads, 2):
        dot = na = nb = 0.0
        for ga, gb in zip(grads[a], grads[b]):
            if ga is None or gb is None or not bool(ga.any()) or not bool(gb.any()):
                continue
            dot += float((ga.double() * gb.double()).sum())
            na += float(ga.double().pow(2).sum())
            nb += float(gb.double().pow(2).sum())
        if na > 0 and nb > 0:
            cosine[f"{a}|{b}"] = dot / math.sqrt(na * nb)
    return {"values": {t: float(found[f"loss_{t}"].detach()) for t in weighted}, "norms": norms, "loss_norm": math.sqrt(total),
            "cosine": cosine}


def summarise(rows: Sequence[dict], clip: float | None) -> dict:
    """The mean over batches of ``term_gradients`` rows, a dict of:

    - ``norms``: ``{term: {part: mean norm}}`` (a batch where the term misses the part counts 0);
    - ``shares``: ``{part: {term: share}}`` on the parts more than one term reaches, each term's
      norm over the sum of the terms' norms there;
    - ``cosine``: ``{"a|b": mean}`` over the batches that have the pair;
    - ``loss_norm``: the whole gradient's norm per batch;
    - ``clipped``: the fraction of batches whose ``loss_norm`` exceeds ``clip`` (None without).
    """
    terms = sorted({t for r in rows for t in r["norms"]}, key=TERMS.index)
    norms = {t: {p: sum(r["norms"].get(t, {}).get(p, 0.0) for r in rows) / len(rows)
                 for p in sorted({p for r in rows for p in r["norms"].get(t, {})})} for t in terms}
    parts = sorted({p for t in terms for p in norms[t]})
    shares = {}
    for p in parts:
        here = {t: norms[t][p] for t in terms if p in norms[t]}
        if len(here) > 1 and sum(here.values()) > 0:
            shares[p] = {t: v / sum(here.values()) for t, v in here.items()}
    pairs = sorted({k for r in rows for k in r["cosine"]})
    cosine = {k: sum(r["cosine"][k] for r in rows if k in r["cosine"]) / sum(k in r["cosine"] for r in rows) for k in pairs}
    loss_norm = [r["loss_norm"] for r in rows]
    clipped = None if not clip else sum(n > clip for n in loss_norm) / len(loss_norm)
    return {"norms": norms, "shares": shares, "cosine": cosine, "loss_norm": loss_norm, "clipped": clipped}


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ckpt", help="a checkpoint of model=dgecn (state_dict loaded strictly); default: the initialisation")
    p.add_argument("--batches", type=int, default=3, help="training batches measured (default 3)")
    p.add_argument("--no-pose", action="store_true", help="leave L_p out (as before model.pose_from_step)")
    p.add_argument("--json", type=Path, help="also write the figures here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. model.lambdas.kp=1.0 extractor=segdriven")
    a = p.parse_args(argv)
    if a.batches < 1:
        p.error("--batches must be >= 1")
    torch.manual_seed(a.seed)
    cfg = compose_train(["model=dgecn", *a.overrides])
    dm, model = build_model(cfg, "fit", a.ckpt)
    model.pose_from_step = 10**12 if a.no_pose else 0
    model.train()
    lambdas = dict(model.lambdas)
    rows = []
    for batch in itertools.islice(iter(dm.train_dataloader()), a.batches):
        rows.append(term_gradients(model, batch, lambdas))
    if not rows:
        raise ValueError("the training loader yields no batch: the train split is empty")
    clip = cfg.trainer.get("gradient_clip_val")
    s = summarise(rows, float(clip) if clip else None)
    terms = list(s["norms"])
    parts = sorted({q for t in terms for q in s["norms"][t]})
    print(f"gradient norms of the weighted terms, the mean over {len(rows)} training batches "
          f"({'--ckpt ' + a.ckpt if a.ckpt else 'the initialisation'}; lambdas {', '.join(f'{t}={lambdas[t]:g}' for t in terms)})")
    print(f"{'part':28s}" + "".join(f"{t:>12s}" for t in terms) + "   shares where shared")
    for q in parts:
        share = s["shares"].get(q)
        print(f"{q:28s}" + "".join(f"{s['norms'][t][q]:12.4g}" if q in s["norms"][t] else f"{'-':>12s}" for t in terms)
              + ("   " + " ".join(f"{t} {v:.2f}" for t, v in share.items()) if share else ""))
    print("cosine between terms over the parameters both reach: " + ", ".join(f"{k} {v:+.3f}" for k, v in s["cosine"].items()))
    print("norm of the loss's gradient per batch: " + ", ".join(f"{n:.3g}" for n in s["loss_norm"])
          + (f" (trainer.gradient_clip_val={float(clip):g}: clipped in {s['clipped']:.0%} of the batches)" if clip else " (no clipping)"))
    result = s | {"values": [r["values"] for r in rows], "lambdas": {t: lambdas[t] for t in terms}, "ckpt": a.ckpt,
                  "batches": len(rows), "overrides": list(a.overrides), "gradient_clip_val": clip}
    write_json(a.json, result)
    return result


if __name__ == "__main__":
    configure_program()
    main()
