"""The dataset folder layout (documented in the README) and output-directory safety."""

from __future__ import annotations

import contextlib
import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Iterator, Mapping

from generator.errors import DatasetError, OutputError
from generator.io import atomic
from generator.io.jsonfile import read_json

MARKER = ".binsynth-dataset"
RUN = "run.json"
ANNOTATIONS = "annotations.json"
MANIFEST = "manifest.json"
CONFIG = "config.yaml"
SCENES = "scenes"
SCENE_RECORD = "scene.json"
SCENE_TIMING = "timing.json"
PARTIAL_SUFFIX = ".partial"


def dataset_file(root: Path, relative) -> Path:
    """The file a dataset record names (relative to the dataset root); a path that leaves the
    dataset, absolute or through ``..`` or a link, is refused."""
    root = Path(root)
    if not isinstance(relative, str) or not relative or Path(relative).is_absolute():
        raise DatasetError(f"{root}: a record names the file {relative!r}, which is not a path inside the dataset")
    path = root / relative
    try:  # every link on the way is followed: one that leads out of the dataset is refused too
        inside = path.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):  # a link loop (RuntimeError before Python 3.13)
        raise DatasetError(f"{root}: a record names the file {relative!r}, a link that leads nowhere") from None
    if not inside:
        raise DatasetError(f"{root}: a record names the file {relative!r}, which lies outside the dataset")
    return path


@contextlib.contextmanager
def new_output_dir(out: Path, replaces: str | None = None) -> Iterator[Path]:
    """A new output directory that appears under its name only when everything in it is written:
    the caller writes into the yielded temporary sibling; on failure nothing is left behind. An
    existing directory holding the file ``replaces`` (an earlier output of the same command) is
    replaced; any other non-empty one is refused."""
    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputError(f"output path {out} exists and is not a directory")
    earlier = out.is_dir() and any(out.iterdir())
    if earlier and not (replaces and (out / replaces).is_file()):
        raise OutputError(f"output directory {out} is not empty")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=PARTIAL_SUFFIX, dir=out.parent))
    except OSError as exc:
        raise OutputError(f"cannot write to {out.parent}: {exc.strerror or exc}") from None
    try:
        yield staging
        if earlier:
            shutil.rmtree(out)
        elif out.is_dir():
            out.rmdir()
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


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
    return read_json(out / SCENES / scene_dir_name(scene_id) / SCENE_RECORD)


def scene_dir_name(scene_id: int) -> str:
    return f"{scene_id:06d}"


# Every view's files: record key -> file name (the view id goes before the suffix).
VIEW_FILES = {"rgb": "rgb.png", "depth": "depth.exr", "instance": "instance.png", "order": "order.json"}


def view_files(scene_id: int, view_id: int, extra: Mapping[str, str] = MappingProxyType({})) -> dict[str, str]:
    """Paths relative to the dataset root of a view's files: ``VIEW_FILES`` and ``extra`` (those of
    its depth sensor, ``generator.sensors.DEPTH_SENSORS``), each name with the view id before its suffix."""
    base = f"{SCENES}/{scene_dir_name(scene_id)}"
    files = {}
    for key, name in {**VIEW_FILES, **extra}.items():
        stem, suffix = name.rsplit(".", 1)
        files[key] = f"{base}/{stem}_{view_id:03d}.{suffix}"
    return files


def prepare_output_dir(out: Path, overwrite: bool, run: dict) -> None:
    """Create ``out``, or resume the same run in it; never touch anything else.

    A non-empty directory is accepted only when it is a binsynth dataset of the same run (then
    leftovers of an interrupted run are removed and finished scenes kept) or, with
    ``overwrite``, any binsynth dataset (then it is replaced).
    """
    if out.is_symlink():  # replacing or resuming through a link would touch what it points at
        raise OutputError(f"output path {out} is a symbolic link; give the directory itself")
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
        if partial.is_symlink() or not partial.is_dir():  # never follow a link out of the dataset
            partial.unlink()
        else:
            shutil.rmtree(partial)
    for temp in list(out.glob(".*.tmp*")) + list((out / SCENES).glob("*/.*.tmp*")):
        temp.unlink()
