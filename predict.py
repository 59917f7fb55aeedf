"""Poses for new images: ``python predict.py ckpt_path=... input=IMAGE_OR_DIR camera=K.json``
(or ``input=BOP_ROOT``); see README.md and ``datamodules/predict.py``."""

import os
import sys

os.environ.setdefault("DGECN_ROOT", os.path.dirname(os.path.abspath(__file__)))

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="predict")
def main(cfg: DictConfig) -> None:
    from datamodules.predict import predict
    from dgecn.run import configure_runtime

    configure_runtime(cfg)

    out = cfg.out or cfg.paths.output_dir
    r = predict(cfg.ckpt_path, cfg.input, out, cfg.get("camera"), cfg.split)
    print(f"{r['images']} images, {r['poses']} poses -> {r['results']}")
    for path, err in r["failed"].items():
        print(f"failed: {path}: {err}", file=sys.stderr)
    if r["failed"]:
        sys.exit(1)


if __name__ == "__main__":
    main()
