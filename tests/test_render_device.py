"""render.device: the choice among the GPUs Cycles lists (hand-made lists), the refusal of gpu where
Cycles lists none and what a dataset records about its device (real bpy and Cycles, on the CPU: no
test needs a GPU)."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from generator.errors import ConfigError, OutputError
from generator.render_device import choose
from tests.conftest import REPO, generate_dataset, read_json

# The order, written out here rather than read from the code: OptiX, CUDA, HIP, oneAPI.
PREFERENCE = ("OPTIX", "CUDA", "HIP", "ONEAPI")

TINY = {"dataset": {"scenes": 1, "views_per_scene": 2, "seed": 5, "min_visible_pixels": 5},
        "camera": {"width": 48, "height": 36, "elevation_deg": [80, 90]},
        "objects": {"count": [2, 3]},
        "render": {"samples": 1, "denoiser": "none", "max_bounces": 1}}
CPU_IMAGE = {"device": "CPU", "backend": None}
CPU_RUN = {"device": "CPU", "backend": None, "devices": []}


@pytest.mark.parametrize("requested", ["auto", "gpu"])
@pytest.mark.parametrize("rank", range(len(PREFERENCE) - 1))
def test_the_better_backend_wins_whatever_order_cycles_lists_them_in(requested, rank):
    better, worse = PREFERENCE[rank], PREFERENCE[rank + 1]
    for listed in ([(worse, "card B"), (better, "card A")], [(better, "card A"), (worse, "card B")]):
        chosen = choose(requested, listed)
        assert (chosen.device, chosen.backend, chosen.names) == ("GPU", better, ("card A",))


def test_every_gpu_of_the_backend_is_enabled_and_an_nvidia_card_goes_through_optix():
    # Cycles lists an NVIDIA card under CUDA and under OptiX: the OptiX entries are taken, both cards
    listed = [("CUDA", "RTX A"), ("CUDA", "RTX B"), ("OPTIX", "RTX A"), ("OPTIX", "RTX B"), ("HIP", "Radeon")]
    chosen = choose("gpu", listed)
    assert chosen.backend == "OPTIX" and chosen.names == ("RTX A", "RTX B")
    assert chosen.record() == {"device": "GPU", "backend": "OPTIX"}
    assert chosen.run_record() == {"device": "GPU", "backend": "OPTIX", "devices": ["RTX A", "RTX B"]}
    assert choose("gpu", [("METAL", "Apple M2")]).record() == {"device": "GPU", "backend": "METAL"}


def test_a_cpu_only_list_gives_the_cpu_for_auto_and_a_one_line_refusal_for_gpu():
    for listed in ([], [("CPU", "AMD EPYC")]):  # a CPU entry (Cycles adds one after GPUs) is no GPU
        assert choose("auto", listed).record() == CPU_IMAGE
        assert choose("auto", listed).run_record() == CPU_RUN
        with pytest.raises(ConfigError) as refused:
            choose("gpu", listed)
        message = str(refused.value)
        assert "\n" not in message and message.startswith("render.device is gpu") and "no GPU" in message
    assert choose("cpu", [("OPTIX", "RTX A")]).record() == CPU_IMAGE  # cpu is the CPU, GPU or not


def test_auto_is_not_written_into_saved_configs_and_cpu_and_gpu_are():
    from generator.config import validate

    assert "device" not in validate({}, "t").to_dict()["render"]  # configs of existing datasets unchanged
    assert validate({"render": {"device": "cpu"}}, "t").to_dict()["render"]["device"] == "cpu"
    with pytest.raises(ConfigError, match="render.device"):
        validate({"render": {"device": "cuda"}}, "t")


def test_a_resume_on_another_device_is_refused_and_a_record_from_before_render_device_is_a_cpu_run(tmp_path):
    from generator.io.dataset_files import Shard, dataset_output_dir, run_record

    def prepare(out, run):
        with dataset_output_dir(out, False, run) as target:
            return target

    cpu = run_record({"dataset": {"seed": 1}}, Shard(0, 1), "0.1.0", CPU_RUN)
    gpu = run_record({"dataset": {"seed": 1}}, Shard(0, 1), "0.1.0",
                     {"device": "GPU", "backend": "CUDA", "devices": ["RTX A"]})
    out = tmp_path / "ds"
    prepare(out, gpu)
    with pytest.raises(OutputError, match="rendered on another device"):
        prepare(out, cpu)
    assert read_json(out / "run.json") == gpu
    older = tmp_path / "older"  # run.json as binsynth wrote it when every run rendered on the CPU
    prepare(older, run_record({"dataset": {"seed": 1}}, Shard(0, 1), "0.1.0"))
    assert prepare(older, cpu) == older


def _gpus_listed() -> bool:
    from generator.blender import devices

    return bool(devices.listed_gpus())


def test_gpu_where_cycles_lists_none_exits_2_in_one_line_and_writes_nothing(tmp_path):
    if _gpus_listed():
        pytest.skip("Cycles lists a GPU on this machine")
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    for extra in ([], ["--shard", "0/2", "--workers", "2"]):
        out = tmp_path / "out"
        result = subprocess.run([sys.executable, "-m", "generator", "generate", "--config", str(config), "--out",
                                 str(out), "--set", "render.device=gpu", "--quiet", *extra],
                                cwd=REPO, capture_output=True, text=True, timeout=300)
        assert result.returncode == 2, result.stderr
        assert result.stderr.strip().splitlines() == [result.stderr.strip()]
        assert result.stderr.startswith("binsynth: config error: render.device is gpu") and result.stdout == ""
        assert not out.exists()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.yaml"]  # no lock or staging beside it


@pytest.mark.parametrize("device", ["auto", "cpu"])
def test_auto_and_cpu_render_on_the_cpu_here_and_the_dataset_says_so(tmp_path, device):
    import bpy

    from generator.config import validate

    if device == "auto" and _gpus_listed():
        pytest.skip("Cycles lists a GPU on this machine: auto takes it")
    config = validate({**TINY, "render": {**TINY["render"], "device": device}}, "tiny")
    out = tmp_path / "ds"
    generate_dataset(config, out)
    assert bpy.context.scene.cycles.device == "CPU"  # what Cycles was told, read back from Blender
    assert read_json(out / "run.json")["render_device"] == CPU_RUN
    images = read_json(out / "annotations.json")["images"]
    assert len(images) == 2 and all(im["render_device"] == CPU_IMAGE for im in images)
    for image in images:  # the scene record holds the same image records
        scene = read_json(out / "scenes" / f"{image['scene_id']:06d}" / "scene.json")
        assert all(im["render_device"] == CPU_IMAGE for im in scene["images"])
    saved = yaml.safe_load((out / "config.yaml").read_text())["render"]
    assert saved.get("device") == (None if device == "auto" else "cpu")


def test_merged_shards_keep_a_shared_device_and_list_different_ones(tmp_path):
    from generator import pipeline
    from generator.config import validate
    from generator.datasets import merge
    from generator.io import atomic
    from generator.io.dataset_files import Shard
    from generator.library import resolve
    from tests.test_architecture import FlatBackend

    config = validate({**TINY, "dataset": {**TINY["dataset"], "scenes": 2, "views_per_scene": 1}}, "tiny")
    shards = [tmp_path / f"shard_{i}" for i in range(2)]
    for i, shard in enumerate(shards):
        pipeline.generate(config, resolve(config), shard, backend=FlatBackend(), shard=Shard(i, 2))
    gpu = {"device": "GPU", "backend": "OPTIX", "devices": ["H100"]}
    for k, (devices, expected) in enumerate((([CPU_RUN, CPU_RUN], CPU_RUN), ([CPU_RUN, gpu], [CPU_RUN, gpu]))):
        for shard, device in zip(shards, devices):  # as two machines would have written them
            atomic.write_json(shard / "run.json", {**read_json(shard / "run.json"), "render_device": device})
        merged = tmp_path / f"merged_{k}"
        merge(merged, shards)
        assert read_json(merged / "run.json")["render_device"] == expected
