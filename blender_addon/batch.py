"""A batch generation in a background process (the same CLI as headless runs), with progress.

The UI only polls: the process writes the dataset, and progress is the number of finished
scene folders, so nothing here can freeze Blender or disagree with a headless run.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import bpy
import yaml

from generator.paths import REPO_ROOT
from generator.io import dataset_files


def command(config_file: Path, out_dir: Path) -> list[str]:
    """The generate command: through this Blender binary when there is one, else the bpy module's Python."""
    args = ["generate", "--config", str(config_file), "--out", str(out_dir), "--quiet"]
    if bpy.app.binary_path:
        return [bpy.app.binary_path, "-b", "--factory-startup", "-P", str(REPO_ROOT / "blender_entry.py"), "--", *args]
    return [sys.executable, "-m", "generator", *args]


class BatchJob:
    def __init__(self, raw_config: dict, out_dir: Path):
        self.out_dir = Path(out_dir)
        self.cancelled = False
        self.scenes = int(raw_config.get("dataset", {}).get("scenes", 1))
        handle, name = tempfile.mkstemp(prefix="binsynth-batch-", suffix=".yaml")
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            yaml.safe_dump(raw_config, stream, sort_keys=False)
        self.config_file = Path(name)
        self.log = tempfile.TemporaryFile()
        import pydantic  # the site-packages with the generator's dependencies (the extension's wheels)

        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]),
                   BINSYNTH_SITE_PACKAGES=str(Path(pydantic.__file__).resolve().parent.parent))
        self.process = subprocess.Popen(command(self.config_file, self.out_dir), cwd=REPO_ROOT, env=env,
                                        stdout=subprocess.DEVNULL, stderr=self.log)

    def done_scenes(self) -> int:
        scenes = self.out_dir / dataset_files.SCENES
        if not scenes.is_dir():
            return 0
        return sum(1 for p in scenes.iterdir() if p.is_dir() and not p.name.endswith(dataset_files.PARTIAL_SUFFIX))

    def finished(self) -> bool:
        return self.process.poll() is not None

    def error(self) -> str | None:
        """The process's one-line error, if it failed."""
        if self.process.returncode in (None, 0) or self.cancelled:
            return None
        self.log.seek(0)
        lines = [line for line in self.log.read().decode("utf-8", "replace").splitlines() if line.strip()]
        return lines[-1] if lines else f"batch exited with code {self.process.returncode}"

    def cancel(self) -> None:
        self.cancelled = True
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()

    def close(self) -> None:
        self.log.close()
        self.config_file.unlink(missing_ok=True)
