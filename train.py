"""Train a model: ``python train.py data=sphere pnp=pointnet`` (see README.md)."""

import os

os.environ.setdefault("DGECN_ROOT", os.path.dirname(os.path.abspath(__file__)))

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    from dgecn.run import configure_runtime, optimized_value, train

    configure_runtime(cfg)

    return optimized_value(train(cfg), cfg.get("optimized_metric"))


if __name__ == "__main__":
    main()
