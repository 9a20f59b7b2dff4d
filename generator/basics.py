"""Leaf module: the error types and small value types that every other module shares.

It imports nothing from ``generator``, so any module can use it without an import cycle.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator


class ConfigError(ValueError):
    """A config problem, phrased as one line for the user."""


class MeshError(ConfigError):
    """A mesh file that cannot be used as it is; the message is one line naming the file."""


def _range_check(lo_name: str, hi_name: str):
    def check(value):
        lo, hi = value
        if lo > hi:
            raise ValueError(f"range [{lo}, {hi}] has {lo_name} > {hi_name}")
        return value

    return check


FloatRange = Annotated[tuple[float, float], AfterValidator(_range_check("low", "high"))]
IntRange = Annotated[tuple[int, int], AfterValidator(_range_check("low", "high"))]
Vector3 = tuple[float, float, float]
