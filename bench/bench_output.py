"""How every bench script ends: its figures as one JSON line on stdout, and in ``--out`` if given."""

from __future__ import annotations

import json
import resource
from pathlib import Path


def emit(result: dict, out: Path | None, sort_keys: bool = False) -> None:
    line = json.dumps(result, sort_keys=sort_keys)
    print(line)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(line + "\n", encoding="utf-8")


def cpu_seconds() -> float:
    """User and system CPU time of this process, all its threads, so far. On a shared machine a
    render's wall time grows with whatever else runs; the CPU time it takes barely does, so the
    benches report both."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime
