"""Checks of datamodule settings at construction time, each naming the config key."""

from __future__ import annotations

from typing import Any

__all__ = ["check_int", "check_number"]


def check_int(key: str, value: Any, lo: int | None = None) -> int:
    """``value`` as an int ``>= lo``, else ``ValueError`` naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or int(value) != value:
        raise ValueError(f"{key} must be an integer, got {value!r}")
    if lo is not None and value < lo:
        raise ValueError(f"{key} must be >= {lo}, got {value}")
    return int(value)


def check_number(key: str, value: Any, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    """``value`` as a float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), else ``ValueError`` naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key} must be a number, got {value!r}")
    v = float(value)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ValueError(f"{key} must be {'>' if lo_open else '>='} {lo}, got {value}")
    if hi is not None and v > hi:
        raise ValueError(f"{key} must be <= {hi}, got {value}")
    return v
