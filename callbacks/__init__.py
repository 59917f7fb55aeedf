"""Lightning callbacks (training guards, visualisation) and Hydra callbacks."""

from .finite_check import FiniteCheck

__all__ = ["FiniteCheck"]
