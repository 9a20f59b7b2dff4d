"""How every bench script ends: its figures as one JSON line on stdout, and in ``--out`` if given."""

from __future__ import annotations

import json
from pathlib import Path


def emit(result: dict, out: Path | None, sort_keys: bool = False) -> None:
    line = json.dumps(result, sort_keys=sort_keys)
    print(line)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(line + "\n", encoding="utf-8")
