"""JSON as datasets hold it: read with one-line errors, numbers written as stable text."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from generator.errors import DatasetError


def read_json(path: Path):
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"), parse_constant=_refuse_constant)
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except OSError as exc:
        raise DatasetError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (ValueError, RecursionError) as exc:  # also cut short, binary or absurdly nested
        raise DatasetError(f"{path}: not valid JSON ({str(exc).splitlines()[0][:120] or type(exc).__name__})") from None


def _refuse_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def rounded(values, digits: int = 9):
    """Nested lists of floats (or an array) rounded for JSON: stable text, no float noise."""
    if isinstance(values, np.ndarray):
        values = values.tolist()
    if isinstance(values, (list, tuple)):
        return [rounded(v, digits) for v in values]
    return round(float(values), digits)
