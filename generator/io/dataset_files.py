"""The dataset folder layout (documented in the README) and output-directory safety."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Iterator, Mapping

from generator.errors import DatasetError, OutputError
from generator.io import atomic
from generator.io.jsonfile import read_json
from generator.render_device import CPU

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


# What a dataset's root holds: a preview or report folder inside a dataset may take no such name.
ENTRIES = (MARKER, RUN, ANNOTATIONS, MANIFEST, CONFIG, SCENES)


def enclosing_dataset(path: Path) -> Path | None:
    """The dataset folder ``path`` lies strictly inside (a folder above it holding ``MARKER``), or None."""
    for parent in Path(path).resolve().parents:
        if (parent / MARKER).is_file():
            return parent
    return None


def check_output(out: Path, reads, what: str = "an input", may_lie_in: Path | None = None,
                 field: str = "output") -> None:
    """The one output-safety check every command's output goes through: ``out`` (the argument
    ``field``) may not be one of the paths the command ``reads`` (named ``what`` in the refusal),
    hold one or lie inside one, nor lie inside any dataset, links followed. Only ``may_lie_in`` (the
    dataset a preview or report is of) may hold it, as a folder directly in its root under none of
    a dataset's own names."""
    target = Path(out).resolve()
    allowed = may_lie_in is not None and target.parent == Path(may_lie_in).resolve() and target.name not in ENTRIES
    for source in map(Path, reads):
        source = source.resolve()
        if target == source or source.is_relative_to(target) or (target.is_relative_to(source) and not allowed):
            raise OutputError(f"{out}: {field}: cannot be {what}, hold one or lie inside one ({source})")
    dataset = enclosing_dataset(target)
    if dataset is not None and not allowed:
        raise OutputError(f"{out}: {field}: lies inside the dataset {dataset}; expected a path outside it")


def _sibling(out: Path, role: str) -> Path:
    """A hidden name beside ``out`` that binsynth keeps for ``out`` alone (lock, replacement, old copy)."""
    return out.parent / f".{out.name}.binsynth-{role}"


@contextlib.contextmanager
def output_lock(out: Path) -> Iterator[None]:
    """Hold the advisory ``fcntl`` lock on the output ``out`` (a lock file beside it, holding the
    holder's pid, removed on release); a second process is refused in one line naming that pid."""
    out = Path(out)
    lock = _sibling(out, "lock")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot write to output directory {out}: {exc.strerror or exc}") from None
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        except OSError as exc:
            raise OutputError(f"cannot write to output directory {out}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise OutputError(f"{out}: in use by another binsynth process (pid {holder}); "
                              "wait for it to end") from None
        try:  # the holder before us may have removed the file between our open and our lock
            current = os.stat(lock, follow_symlinks=False)
        except FileNotFoundError:
            current = None
        if current is not None and current.st_ino == os.fstat(fd).st_ino:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        yield
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)  # while still held: a process that opened it before retries on the new file
        os.close(fd)


def set_aside(out: Path) -> Path | None:
    """Where a replacement that a kill interrupted set the old folder ``out`` aside, or None."""
    old = _sibling(Path(out), "old")
    return old if old.is_dir() and not old.is_symlink() else None


def _remove(path: Path) -> None:
    """Remove what binsynth left under one of its own names (a link is removed, never followed)."""
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)


def _recover_swap(out: Path) -> None:
    """Finish or undo a replacement a kill interrupted (held under the output's lock): the old
    folder set aside is put back when nothing took its place, and removed when something did."""
    old = set_aside(out)
    if old is not None:
        if out.exists() or out.is_symlink():
            shutil.rmtree(old)
        else:
            old.rename(out)


def _swap_in(staging: Path, out: Path) -> None:
    """Put the finished ``staging`` folder at ``out``, whose earlier content is removed only once
    the new one is in place (a kill between the renames is undone by ``_recover_swap``)."""
    old = _sibling(out, "old")
    if out.exists():
        out.rename(old)
    staging.rename(out)
    atomic.fsync_dir(out.parent)
    if old.exists():
        shutil.rmtree(old)


@contextlib.contextmanager
def new_output_dir(out: Path, reads, marker: str | None = None, may_lie_in: Path | None = None,
                   what: str = "an input") -> Iterator[Path]:
    """A new output directory, under the output lock, that appears under its name only when
    everything in it is written: the caller writes into the yielded temporary sibling; on failure
    nothing is left behind. With ``marker`` (a file name naming the command) the folder is marked
    as that command's, and an existing folder holding the same marker, and no dataset, is replaced;
    any other non-empty one is refused. ``reads``, ``may_lie_in`` and ``what``: see ``check_output``."""
    out = Path(out)
    check_output(out, reads, what, may_lie_in)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputError(f"output path {out} exists and is not a directory")
    with output_lock(out):
        _recover_swap(out)
        earlier = out.is_dir() and any(out.iterdir())
        if earlier and not (marker and (out / marker).is_file() and not (out / MARKER).exists()):
            raise OutputError(f"output directory {out} is not empty")
        staging = _sibling(out, "staging" + PARTIAL_SUFFIX)  # one at a time under the lock: one left was killed
        _remove(staging)
        try:
            staging.mkdir()
        except OSError as exc:
            raise OutputError(f"cannot write to {out.parent}: {exc.strerror or exc}") from None
        try:
            if marker:
                atomic.write_text(staging / marker, "made by binsynth; replaced by the same command\n")
            yield staging
            if out.is_dir() and not earlier:
                out.rmdir()
            _swap_in(staging, out)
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


def run_record(config: dict, shard: Shard, version: str, render_device: dict | list | None = None) -> dict:
    """What makes two runs the same run: an interrupted one may be finished only by its twin, on the
    same render device (``RenderDevice.run_record()``; a merge of shards rendered on different ones
    lists them), as another device's noise differs. None: a backend without Cycles."""
    return {"config": config, "shard": shard.text(), "binsynth_version": version,
            **({"render_device": render_device} if render_device is not None else {})}


def same_run(stored: dict | None, run: dict) -> bool:
    """``stored`` (a dataset's run record) is ``run``; a record without a render device is a CPU run,
    as every run was before render.device (and a backend without Cycles)."""
    def device(record: dict):
        return record.get("render_device", CPU.run_record())

    return stored is not None and {**stored, "render_device": device(stored)} == {**run, "render_device": device(run)}


def scene_record_name(scene_id: int) -> str:
    """A scene's record, relative to the dataset root."""
    return f"{SCENES}/{scene_dir_name(scene_id)}/{SCENE_RECORD}"


def scene_complete(out: Path, scene_id: int) -> bool:
    return (out / scene_record_name(scene_id)).is_file()


def read_scene_record(out: Path, scene_id: int) -> dict:
    return read_json(dataset_file(out, scene_record_name(scene_id)))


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


@contextlib.contextmanager
def dataset_output_dir(out: Path, overwrite: bool, run: dict, reads=()) -> Iterator[Path]:
    """The folder a run writes its dataset into, held under the output lock for the caller's block;
    never touches anything but ``out`` and binsynth's own hidden names beside it.

    A new or empty ``out``, or one holding an interrupted run of the same ``run`` (resumed: its
    leftovers removed, finished scenes kept), is written in place. With ``overwrite`` and any
    binsynth dataset in ``out``, the new dataset is built beside it (``.NAME.binsynth-new``, itself
    resumed after a kill) and replaces ``out`` only when the block ends without error, so a kill at
    any moment leaves the old dataset or the new one. Any other non-empty ``out`` is refused.
    """
    out = Path(out)
    check_output(out, reads)
    if out.is_symlink():  # replacing or resuming through a link would touch what it points at
        raise OutputError(f"output path {out} is a symbolic link; give the directory itself")
    if out.exists() and not out.is_dir():
        raise OutputError(f"output path {out} exists and is not a directory")
    with output_lock(out):
        _recover_swap(out)
        target = out
        if out.is_dir() and any(out.iterdir()):
            if not (out / MARKER).is_file():
                if overwrite:
                    raise OutputError(f"refusing to overwrite {out}: it is not a binsynth dataset ({MARKER} missing)")
                raise OutputError(f"output directory {out} is not empty; choose another or pass --overwrite")
            if overwrite:
                target = _sibling(out, "new")
                if target.is_symlink() or not target.is_dir() or not same_run(read_run(target), run):
                    _remove(target)  # an earlier replacement of another run (one of this run is resumed)
            elif not same_run(read_run(out), run):
                raise OutputError(f"output directory {out} holds a dataset of another config, shard or binsynth "
                                  f"version, or rendered on another device; choose another or pass --overwrite")
        init_dataset_dir(target, run)
        yield target
        if target != out:
            _swap_in(target, out)


def init_dataset_dir(out: Path, run: dict) -> None:
    """Make ``out`` a dataset of ``run``, or resume the one it is (its leftovers removed)."""
    if (out / MARKER).is_file():
        _remove_leftovers(out)
        return
    try:
        (out / SCENES).mkdir(parents=True, exist_ok=True)
        (out / MARKER).write_text("binsynth dataset\n", encoding="utf-8")
        atomic.write_json(out / RUN, run)
    except OSError as exc:
        raise OutputError(f"cannot write to output directory {out}: {exc.strerror or exc}") from None


def read_run(out: Path) -> dict | None:
    """The run record of a dataset directory, or None when it is missing or unreadable (a link
    leaving the dataset is refused)."""
    path = dataset_file(out, RUN)
    try:
        return read_json(path)
    except DatasetError:
        return None


def stray_files(out: Path) -> list[Path]:
    """What an interrupted or concurrent run leaves in a dataset: partial scenes and temp files."""
    return sorted((out / SCENES).glob("*" + PARTIAL_SUFFIX)) + sorted(
        list(out.glob(atomic.TEMP_GLOB)) + list((out / SCENES).glob("*/" + atomic.TEMP_GLOB)))


def _remove_leftovers(out: Path) -> None:
    """Partial scenes and temp files of a killed run; finished files are never touched."""
    for stray in stray_files(out):
        if stray.is_symlink() or not stray.is_dir():  # never follow a link out of the dataset
            stray.unlink()
        else:
            shutil.rmtree(stray)
