"""Shards on a Ray cluster: one task per shard, each in its own Blender subprocess.

A shard's command resumes its own output directory, so a retried task (the node died, or the
process crashed) finishes the shard instead of starting over. Output directories must be on
storage every node sees.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


class DistributedError(RuntimeError):
    """The cluster run could not be done."""


def shard_command(config: Path, out: Path, index: int, count: int, overrides: list[str]) -> list[str]:
    command = [sys.executable, "-m", "generator", "generate", "--config", str(config), "--out", str(out),
               "--shard", f"{index}/{count}", "--quiet"]
    for override in overrides:
        command += ["--set", override]
    return command


def _run_shard(command: list[str]) -> str:
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        message = (result.stderr.strip().splitlines() or ["no message"])[-1]
        raise RuntimeError(f"shard command failed ({result.returncode}): {message}")
    return command[command.index("--out") + 1]


def run_on_ray(config: Path, out_root: Path, num_shards: int, *, address: str | None, retries: int,
               cpus_per_shard: float, overrides: list[str], gpus_per_shard: float = 0,
               on_done=None) -> list[Path]:
    """Run every shard as a Ray task, on a node with ``gpus_per_shard`` GPUs free for it; returns the
    shard directories (``out_root/shard_<i>``)."""
    try:
        import ray
    except ImportError:
        raise DistributedError("Ray is not installed: pip install 'binsynth[ray]'") from None
    config, out_root = config.resolve(), out_root.resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=cpus_per_shard, num_gpus=gpus_per_shard, max_retries=retries,
                          retry_exceptions=True)(_run_shard)
        dirs = [out_root / f"shard_{i:04d}" for i in range(num_shards)]
        pending = {task.remote(shard_command(config, d, i, num_shards, overrides)): d for i, d in enumerate(dirs)}
        failures = []
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                directory = pending.pop(ref)
                try:
                    ray.get(ref)
                    if on_done:
                        on_done(directory)
                except Exception as exc:  # a task that failed after all its retries
                    failures.append(f"{directory.name}: {str(exc).strip().splitlines()[-1]}")
        if failures:
            raise DistributedError(f"{len(failures)} shard(s) failed after {retries} retries: {'; '.join(failures)}")
        return dirs
    finally:
        if started_here:
            ray.shutdown()
