"""LightningModules: one per training stage."""

from .pnp_stage import PnPStage

__all__ = ["PnPStage"]
