"""The dataset folder layout (documented in the README) and output-directory safety."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from generator.writers import atomic

MARKER = ".binsynth-dataset"
RUN = "run.json"
ANNOTATIONS = "annotations.json"
MANIFEST = "manifest.json"
CONFIG = "config.yaml"
SCENES = "scenes"
SCENE_RECORD = "scene.json"
SCENE_TIMING = "timing.json"
PARTIAL_SUFFIX = ".partial"


class OutputError(RuntimeError):
    """The output directory cannot be used."""


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count``: the scenes whose index is congruent to ``index`` modulo ``count``."""

    index: int
    count: int

    @classmethod
    def parse(cls, text: str) -> "Shard":
        index, sep, count = text.partition("/")
        try:
            shard = cls(int(index), int(count)) if sep else None
        except ValueError:
            shard = None
        if shard is None or shard.count < 1 or not 0 <= shard.index < shard.count:
            raise ValueError(f"--shard {text!r}: expected I/N with 0 <= I < N")
        return shard

    def scene_ids(self, scenes: int) -> list[int]:
        return list(range(self.index, scenes, self.count))

    def text(self) -> str:
        return f"{self.index}/{self.count}"


def run_record(config: dict, shard: Shard, version: str) -> dict:
    """What makes two runs the same run: an interrupted one may be finished only by its twin."""
    return {"config": config, "shard": shard.text(), "binsynth_version": version}


def scene_complete(out: Path, scene_id: int) -> bool:
    return (out / SCENES / scene_dir_name(scene_id) / SCENE_RECORD).is_file()


def read_scene_record(out: Path, scene_id: int) -> dict:
    path = out / SCENES / scene_dir_name(scene_id) / SCENE_RECORD
    return json.loads(path.read_text(encoding="utf-8"))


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


def prepare_output_dir(out: Path, overwrite: bool, run: dict) -> None:
    """Create ``out``, or resume the same run in it; never touch anything else.

    A non-empty directory is accepted only when it is a binsynth dataset of the same run (then
    leftovers of an interrupted run are removed and finished scenes kept) or, with
    ``overwrite``, any binsynth dataset (then it is replaced).
    """
    if out.exists() and not out.is_dir():
        raise OutputError(f"output path {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            if overwrite:
                raise OutputError(f"refusing to overwrite {out}: it is not a binsynth dataset ({MARKER} missing)")
            raise OutputError(f"output directory {out} is not empty; choose another or pass --overwrite")
        if overwrite:
            shutil.rmtree(out)
        elif read_run(out) != run:
            raise OutputError(f"output directory {out} holds a dataset of another config, shard or binsynth "
                              f"version; choose another or pass --overwrite")
        else:
            _remove_leftovers(out)
            return
    try:
        (out / SCENES).mkdir(parents=True, exist_ok=True)
        (out / MARKER).write_text("binsynth dataset\n", encoding="utf-8")
        atomic.write_json(out / RUN, run)
    except OSError as exc:
        raise OutputError(f"cannot write to output directory {out}: {exc.strerror or exc}") from None


def read_run(out: Path) -> dict | None:
    """The run record of a dataset directory, or None when it is missing or unreadable."""
    try:
        return json.loads((out / RUN).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _remove_leftovers(out: Path) -> None:
    """Partial scenes and temp files of a killed run; finished files are never touched."""
    for partial in (out / SCENES).glob("*" + PARTIAL_SUFFIX):
        shutil.rmtree(partial)
    for temp in list(out.glob(".*.tmp*")) + list((out / SCENES).glob("*/.*.tmp*")):
        temp.unlink()


def load_dataset_config(root: Path):
    """The dataset's saved config (tools that rebuild meshes from the recipes, such as the BOP
    export and ADD, resolve it to its library)."""
    from generator.config import load_config

    return load_config(Path(root) / CONFIG)
