"""The dataset folder layout (documented in the README) and output-directory safety."""

from __future__ import annotations

import shutil
from pathlib import Path

MARKER = ".binsynth-dataset"
ANNOTATIONS = "annotations.json"
MANIFEST = "manifest.json"
CONFIG = "config.yaml"
SCENES = "scenes"
SCENE_RECORD = "scene.json"
PARTIAL_SUFFIX = ".partial"


class OutputError(RuntimeError):
    """The output directory cannot be used."""


def scene_dir_name(scene_id: int) -> str:
    return f"{scene_id:06d}"


def view_files(scene_id: int, view_id: int) -> dict[str, str]:
    """Paths relative to the dataset root."""
    base = f"{SCENES}/{scene_dir_name(scene_id)}"
    return {
        "rgb": f"{base}/rgb_{view_id:03d}.png",
        "depth": f"{base}/depth_{view_id:03d}.exr",
        "instance": f"{base}/instance_{view_id:03d}.png",
        "order": f"{base}/order_{view_id:03d}.json",
    }


def prepare_output_dir(out: Path, overwrite: bool) -> None:
    """Create ``out`` (refusing to touch a non-empty directory unless it is a dataset and overwrite is set)."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"output path {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise OutputError(f"output directory {out} is not empty; choose another or pass --overwrite")
        if not (out / MARKER).is_file():
            raise OutputError(f"refusing to overwrite {out}: it is not a binsynth dataset ({MARKER} missing)")
        shutil.rmtree(out)
    try:
        (out / SCENES).mkdir(parents=True, exist_ok=True)
        (out / MARKER).write_text("binsynth dataset\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"cannot write to output directory {out}: {exc.strerror or exc}") from None
