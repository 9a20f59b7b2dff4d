"""Deterministic shards, crash-safe resume, merge and validate (real bpy, tiny scenes)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from tests.conftest import REPO, read_json

SMALL = {
    "dataset": {"scenes": 3, "views_per_scene": 2, "seed": 21, "min_visible_pixels": 5},
    "camera": {"width": 64, "height": 48},
    "objects": {"count": [3, 4]},
    "render": {"samples": 1, "denoiser": "none"},
}


def cli(*args, check=True):
    result = subprocess.run([sys.executable, "-m", "generator", *map(str, args)], cwd=REPO, capture_output=True,
                            text=True, timeout=600)
    if check:
        assert result.returncode == 0, result.stderr
    return result


@pytest.fixture(scope="module")
def small_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("small") / "small.yaml"
    path.write_text(yaml.safe_dump(SMALL))
    return path


@pytest.fixture(scope="module")
def single_run(tmp_path_factory, small_config):
    out = tmp_path_factory.mktemp("single") / "ds"
    cli("generate", "--config", small_config, "--out", out, "--quiet")
    return out


def test_shards_are_independent_of_the_shard_count_and_merge_to_the_single_run(tmp_path, small_config,
                                                                               single_run):
    shards = []
    for index in range(3):
        out = tmp_path / f"shard{index}"
        cli("generate", "--config", small_config, "--out", out, "--shard", f"{index}/3", "--quiet")
        assert read_json(out / "manifest.json")["scene_ids"] == [index]
        shards.append(out)
    # each scene's files equal the single run's, byte for byte, whatever the shard count
    for index, shard in enumerate(shards):
        name = f"scenes/{index:06d}/scene.json"
        assert (shard / name).read_bytes() == (single_run / name).read_bytes()
    merged = tmp_path / "merged"
    result = cli("merge", merged, *shards)
    assert "merged 3 scenes from 3 shards" in result.stdout
    assert (merged / "annotations.json").read_bytes() == (single_run / "annotations.json").read_bytes()
    assert cli("validate", merged).returncode == 0
    # the merged scenes are hard links of the shards' files (same disk): no copy of the images
    for index, shard in enumerate(shards):
        for path in (shard / "scenes" / f"{index:06d}").iterdir():
            linked = merged / "scenes" / f"{index:06d}" / path.name
            assert os.stat(linked).st_ino == os.stat(path).st_ino and os.stat(path).st_nlink >= 2, path

    # refusals: a shard listed twice (duplicate scenes), a shard of another config
    again = cli("merge", tmp_path / "dup", shards[0], shards[0], check=False)
    assert again.returncode == 1 and "appear in more than one shard" in again.stderr
    other_config = tmp_path / "other.yaml"
    other_config.write_text(yaml.safe_dump({**SMALL, "dataset": {**SMALL["dataset"], "seed": 22}}))
    other = tmp_path / "other"
    cli("generate", "--config", other_config, "--out", other, "--shard", "1/3", "--quiet")
    refused = cli("merge", tmp_path / "mixed", shards[0], other, check=False)
    assert refused.returncode == 1 and "different config" in refused.stderr
    gaps = cli("merge", tmp_path / "gappy", shards[0], shards[2])
    assert "scenes missing from the shards: [1]" in gaps.stderr
    assert read_json(tmp_path / "gappy" / "manifest.json")["missing_scenes"] == [1]


def test_resume_after_simulated_crashes_equals_an_uninterrupted_run(tmp_path, small_config, single_run):
    out = tmp_path / "ds"
    shutil.copytree(single_run, out)
    # killed after scene 2 was written but before the dataset files: they are missing
    (out / "annotations.json").unlink()
    (out / "manifest.json").unlink()
    # killed while scene 1 was being written: its directory is still partial, a file half written
    (out / "scenes" / "000001").rename(out / "scenes" / "000001.partial")
    (out / "scenes" / "000001.partial" / "scene.json").unlink()
    (out / "scenes" / "000001.partial" / "rgb_001.png").write_bytes(b"\x89PNG trunc")
    # a temp file of an atomic write that never got renamed
    (out / ".annotations.json.abc123.tmp.json").write_text("{")
    before = (out / "scenes" / "000000" / "rgb_000.png").stat().st_mtime_ns

    cli("generate", "--config", small_config, "--out", out, "--quiet")
    assert (out / "annotations.json").read_bytes() == (single_run / "annotations.json").read_bytes()
    assert (out / "scenes" / "000001" / "scene.json").read_bytes() == \
        (single_run / "scenes" / "000001" / "scene.json").read_bytes()
    assert (out / "scenes" / "000000" / "rgb_000.png").stat().st_mtime_ns == before  # finished scene untouched
    assert not list(out.rglob("*.partial")) and not list(out.glob(".*.tmp*"))
    assert cli("validate", out).returncode == 0


def test_resume_after_a_real_sigkill(tmp_path, small_config, single_run):
    out = tmp_path / "ds"
    process = subprocess.Popen([sys.executable, "-m", "generator", "generate", "--config", str(small_config),
                                "--out", str(out), "--quiet"], cwd=REPO, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while not (out / "scenes" / "000000" / "scene.json").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    assert not (out / "annotations.json").exists()
    # the same command again finishes the run
    cli("generate", "--config", small_config, "--out", out, "--quiet")
    assert (out / "annotations.json").read_bytes() == (single_run / "annotations.json").read_bytes()


def test_resume_refuses_a_different_config(tmp_path, small_config, single_run):
    out = tmp_path / "ds"
    shutil.copytree(single_run, out)
    result = cli("generate", "--config", small_config, "--out", out, "--seed", "99", check=False)
    assert result.returncode == 1 and "another config, shard or binsynth version" in result.stderr


def test_validate_catches_a_deleted_image_a_truncated_json_and_a_corrupted_mask(tmp_path, single_run):
    deleted = tmp_path / "deleted"
    shutil.copytree(single_run, deleted)
    (deleted / "scenes" / "000002" / "rgb_001.png").unlink()
    result = cli("validate", deleted, check=False)
    assert result.returncode == 1
    assert "rgb_001.png: missing" in result.stdout

    truncated = tmp_path / "truncated"
    shutil.copytree(single_run, truncated)
    text = (truncated / "annotations.json").read_text()
    (truncated / "annotations.json").write_text(text[: len(text) // 2])
    result = cli("validate", truncated, check=False)
    assert result.returncode == 1 and "annotations.json: not valid JSON" in result.stdout

    corrupted = tmp_path / "corrupted"
    shutil.copytree(single_run, corrupted)
    coco = read_json(corrupted / "annotations.json")
    image = coco["images"][0]
    instance_path = corrupted / image["instance_file"]
    from generator.io.images import read_instance_png, write_instance_png
    instance = read_instance_png(instance_path)
    target = next(a for a in coco["annotations"] if a["image_id"] == image["id"])
    ys, xs = np.nonzero(instance == target["instance_id"])
    instance[ys[0], xs[0]] = 0  # one pixel of one mask flipped
    write_instance_png(instance_path, instance)
    result = cli("validate", corrupted, check=False)
    assert result.returncode == 1
    assert f"annotation {target['id']}: mask differs from the instance map" in result.stdout
    assert json.loads((single_run / "annotations.json").read_text())  # the original is untouched


def test_two_workers_give_the_same_dataset_as_one(tmp_path, small_config, single_run):
    out = tmp_path / "ds"
    cli("generate", "--config", small_config, "--out", out, "--workers", "2", "--quiet")
    assert (out / "annotations.json").read_bytes() == (single_run / "annotations.json").read_bytes()
    import bpy

    assert read_json(out / "manifest.json")["blender_version"] == bpy.app.version_string  # the workers' Blender


# Ray's scheduling and the merge are the same on either wheel; each shard is a `generate`, tested on both.
@pytest.mark.one_wheel
def test_ray_runs_shards_on_a_local_instance_and_merges_them(tmp_path, small_config, single_run):
    merged = tmp_path / "merged"
    result = cli("ray-submit", "--config", small_config, "--out", tmp_path / "shards", "--num-shards", "2",
                 "--cpus-per-shard", "1", "--merge", merged)
    assert result.stdout.count("shard done:") == 2
    assert (merged / "annotations.json").read_bytes() == (single_run / "annotations.json").read_bytes()


def test_report_page_shows_the_dataset(tmp_path, single_run):
    out = tmp_path / "report"
    result = cli("report", single_run, "--out", out)
    page = (out / "index.html").read_text()
    coco = read_json(single_run / "annotations.json")
    assert f"<th>images</th><td>{len(coco['images'])}</td>" in page
    for plot in ("objects_per_class.png", "difficulty.png", "occlusion.png", "layers.png", "render_time.png"):
        assert (out / plot).stat().st_size > 1000 and plot in page
    assert (out / "previews" / "contact_sheet.png").is_file()
    assert "wrote" in result.stdout
