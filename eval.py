"""Evaluate a model: ``python eval.py data=sphere pnp=ransac_epnp`` (see README.md)."""

import os

os.environ.setdefault("DGECN_ROOT", os.path.dirname(os.path.abspath(__file__)))

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    from dgecn.run import configure_runtime, evaluate

    configure_runtime(cfg)

    evaluate(cfg)


if __name__ == "__main__":
    main()
