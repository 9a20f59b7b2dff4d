"""Changes that are not meant to alter outputs do not: a dataset generated on the pure-numpy
FlatBackend (labels, sensor depth and grasps on, no Blender, so the same on both wheels) and its BOP
and MetaGraspNet exports, each made in a fresh process, hold the bytes recorded in
tests/data/flat_dataset_digests.json.

The digests were first written by the code before issue 25's restructure (commit 2895a0e), which
left them unchanged; they were rewritten since, on purpose, by issues 26-28 (the exports' lens,
visibility and MetaGraspNet fields, exact jaw contacts, collisions against the drawn meshes) and by
issue 30 (each image record says what rendered it: `render_device`, null on this backend; the
config default of render.samples, 6, in config.yaml and run.json) and by issue 29 (the physics
section's cloth settings, in config.yaml and run.json). A
change that alters outputs on purpose regenerates them (run `_digests` below from a shell) and says
so in its commit."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.pure  # no Blender: the same on both wheels, run on one (Makefile)

DIGESTS = REPO / "tests" / "data" / "flat_dataset_digests.json"

GENERATE = """
import sys
from pathlib import Path
from generator import pipeline
from generator.config import validate
from generator.library import resolve
from tests.test_architecture import FlatBackend

config = validate({"dataset": {"scenes": 2, "views_per_scene": 2, "seed": 3, "min_visible_pixels": 10},
                   "camera": {"width": 96, "height": 72, "elevation_deg": [80, 90]},
                   "objects": {"count": [4, 6], "classes": {"box": 1, "can": 1, "mug": 1}},
                   "sensor": {"depth": {"model": "structured_light"}},
                   "grasps": {"enabled": True}}, "flat")
pipeline.generate(config, resolve(config), Path(sys.argv[1]), backend=FlatBackend())
"""


def _run(*args: str) -> None:
    result = subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-2000:]


def _digests(out: Path) -> dict[str, str]:
    _run("-c", GENERATE, str(out / "dataset"))
    for fmt in ("bop", "metagraspnet"):
        _run("-m", "generator", "export", str(out / "dataset"), str(out / fmt), "--format", fmt)
    # the manifest and timing records hold run times and memory, which vary from run to run
    return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(out.rglob("*")) if p.is_file() and p.name not in ("manifest.json", "timing.json")}


def test_a_dataset_and_both_exports_hold_the_recorded_bytes(tmp_path):
    expected = json.loads(DIGESTS.read_text(encoding="utf-8"))
    found = _digests(tmp_path)
    assert sorted(found) == sorted(expected)
    changed = [name for name in expected if found[name] != expected[name]]
    assert not changed, changed
