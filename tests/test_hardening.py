"""Bad input as a new user gives it: every command ends in one line and a non-zero exit, never a
traceback, never a corrupt dataset, and never touches a file outside the dataset. Explicit
regressions first, then property tests (hypothesis) over random configs and damaged datasets."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from generator import cli
from generator.datasets import validate_dataset
from generator.io import dataset_files
from tests.conftest import REPO, TINY_CONFIG, read_json

SMALL = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 2, "views_per_scene": 1},
         "camera": {**TINY_CONFIG["camera"], "width": 64, "height": 48}, "objects": {"count": [3, 4]}}


def run_cli(*args) -> tuple[int, str]:
    """The CLI in this process: (exit code, stderr). Any exception escaping it fails the test."""
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main([str(a) for a in args])
    return code, stderr.getvalue()


def assert_one_line_error(code: int, stderr: str, *expected: str) -> None:
    assert code != 0, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("binsynth: "), stderr
    assert "Traceback" not in stderr
    for text in expected:
        assert text in lines[0], lines[0]


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    config = tmp_path_factory.mktemp("cfg") / "small.yaml"
    config.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    out = tmp_path_factory.mktemp("hard") / "ds"
    assert run_cli("generate", "--config", config, "--out", out, "--quiet")[0] == 0
    assert validate_dataset(out) == []
    return out


def copy_of(dataset: Path, tmp_path: Path, name: str = "copy") -> Path:
    target = tmp_path / name
    shutil.copytree(dataset, target)
    return target


def edit_annotations(root: Path, change) -> None:
    coco = read_json(root / dataset_files.ANNOTATIONS)
    change(coco)
    (root / dataset_files.ANNOTATIONS).write_text(json.dumps(coco), encoding="utf-8")


# --- paths that leave the dataset ------------------------------------------------------------------

def test_a_record_naming_a_file_outside_the_dataset_is_refused_by_every_command(small_dataset, tmp_path):
    outside = tmp_path / "outside.png"
    shutil.copy(small_dataset / read_json(small_dataset / dataset_files.ANNOTATIONS)["images"][0]["file_name"], outside)
    damaged = copy_of(small_dataset, tmp_path)
    edit_annotations(damaged, lambda c: c["images"][0].update(file_name="../outside.png"))
    problems = validate_dataset(damaged)
    assert any("outside the dataset" in p for p in problems), problems
    assert_one_line_error(*run_cli("export", damaged, tmp_path / "bop"), "outside the dataset")
    assert not (tmp_path / "bop").exists()  # nothing half-written, nothing copied
    assert_one_line_error(*run_cli("preview", damaged, "--out", tmp_path / "pv"), "outside the dataset")
    assert not (tmp_path / "pv").exists()
    # a traversal in a shard's scene record is not merged
    shard = copy_of(small_dataset, tmp_path, "shard")
    record_path = next((shard / "scenes").glob("*/scene.json"))
    record = read_json(record_path)
    record["images"][0]["depth_file"] = "/etc/passwd"
    record_path.write_text(json.dumps(record), encoding="utf-8")
    assert_one_line_error(*run_cli("merge", tmp_path / "merged", shard), "not a path inside the dataset")
    assert not (tmp_path / "merged").exists()


def test_merging_a_shard_into_itself_or_into_a_folder_inside_it_is_refused(small_dataset, tmp_path):
    shard = copy_of(small_dataset, tmp_path)
    for target in (shard, shard / "scenes" / "merged"):
        assert_one_line_error(*run_cli("merge", target, shard), "cannot be a shard")
    assert validate_dataset(shard) == []


# --- damaged datasets -------------------------------------------------------------------------------

@pytest.mark.parametrize("damage", ["truncated_annotations", "scene_removed", "png_random_bytes", "exr_removed"])
def test_damaged_datasets_give_one_line_from_every_reading_command(small_dataset, tmp_path, damage):
    damaged = copy_of(small_dataset, tmp_path)
    scene = sorted((damaged / "scenes").iterdir())[-1]
    if damage == "truncated_annotations":
        text = (damaged / dataset_files.ANNOTATIONS).read_text(encoding="utf-8")
        (damaged / dataset_files.ANNOTATIONS).write_text(text[: len(text) // 3], encoding="utf-8")
    elif damage == "scene_removed":
        shutil.rmtree(scene)
    elif damage == "png_random_bytes":
        (scene / "rgb_000.png").write_bytes(np.random.default_rng(0).bytes(300))
    else:
        (scene / "depth_000.exr").unlink()
    (tmp_path / "poses.json").write_text("[]", encoding="utf-8")
    commands = [("preview", damaged, "--out", tmp_path / "pv"), ("report", damaged, "--out", tmp_path / "rep"),
                ("export", damaged, tmp_path / "bop"), ("evaluate-poses", "--dataset", damaged, "--pred", tmp_path / "poses.json")]
    reads = {"truncated_annotations": {"preview", "report", "export", "evaluate-poses"},
             "scene_removed": {"preview", "report", "export", "evaluate-poses"},
             "png_random_bytes": {"preview", "report", "export"}, "exr_removed": {"export"}}[damage]
    for command in commands:
        code, stderr = run_cli(*command)
        if command[0] in reads:
            assert_one_line_error(code, stderr)
        else:
            assert code == 0, stderr  # the damaged file is not one this command reads
    assert validate_dataset(damaged)
    for folder in ("pv", "rep", "bop"):  # a failed command leaves no half-written folder behind
        assert not (tmp_path / folder).exists() or (tmp_path / folder / "index.html").is_file() \
            or (tmp_path / folder / "contact_sheet.png").is_file()
    assert not list(tmp_path.glob(".*.partial"))


def test_a_failed_export_leaves_nothing_and_the_rerun_works(small_dataset, tmp_path):
    damaged = copy_of(small_dataset, tmp_path)
    (sorted((damaged / "scenes").iterdir())[-1] / "rgb_000.png").write_bytes(b"not a png")
    assert_one_line_error(*run_cli("export", damaged, tmp_path / "bop"), "not a readable PNG")
    assert not (tmp_path / "bop").exists() and not list(tmp_path.glob(".bop.*"))
    assert run_cli("export", small_dataset, tmp_path / "bop")[0] == 0
    assert (tmp_path / "bop" / "models" / "models_info.json").is_file()
    # an earlier report or preview is replaced; a folder of other files is not
    assert run_cli("report", small_dataset, "--out", tmp_path / "rep")[0] == 0
    assert run_cli("report", small_dataset, "--out", tmp_path / "rep")[0] == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me", encoding="utf-8")
    assert_one_line_error(*run_cli("preview", small_dataset, "--out", tmp_path / "mine"), "not empty")
    assert (tmp_path / "mine" / "notes.txt").read_text(encoding="utf-8") == "keep me"


@pytest.mark.parametrize("command", ["export", "preview"])
def test_an_output_path_that_is_a_file_is_refused(small_dataset, tmp_path, command):
    target = tmp_path / "a_file"
    target.write_text("mine", encoding="utf-8")
    args = (command, small_dataset, target) if command == "export" else (command, small_dataset, "--out", target)
    assert_one_line_error(*run_cli(*args), "is not a directory")
    assert target.read_text(encoding="utf-8") == "mine"


# --- output directories and links -------------------------------------------------------------------

def test_overwrite_through_a_symlink_and_a_linked_partial_scene_touch_nothing_outside(small_dataset, tmp_path):
    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump(SMALL), encoding="utf-8")
    real = copy_of(small_dataset, tmp_path, "real")
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    assert_one_line_error(*run_cli("generate", "--config", config, "--out", tmp_path / "link", "--overwrite", "--quiet"),
                          "symbolic link")
    assert validate_dataset(real) == []
    # a resumed run removes a leftover partial scene; one that is a link goes, what it points at stays
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("keep", encoding="utf-8")
    resumed = copy_of(small_dataset, tmp_path, "resumed")
    (resumed / "scenes" / "000007.partial").symlink_to(victim, target_is_directory=True)
    assert run_cli("generate", "--config", config, "--out", resumed, "--quiet")[0] == 0
    assert (victim / "keep.txt").read_text(encoding="utf-8") == "keep"
    assert not (resumed / "scenes" / "000007.partial").exists()


def test_a_full_disk_keeps_every_finished_scene_and_ends_in_one_line(tmp_path):
    """RLIMIT_FSIZE just below the size annotations.json needs: the run fails when it writes that
    file, or earlier in a render (a per-file limit also bounds Blender's scratch files)."""
    # enough scenes that annotations.json outgrows every file written before it (scene.json, Blender's
    # scratch EXR of one view)
    small = {**SMALL, "dataset": {**SMALL["dataset"], "scenes": 4, "min_visible_pixels": 2},
             "camera": {**SMALL["camera"], "width": 16, "height": 12}}
    config = tmp_path / "small.yaml"
    config.write_text(yaml.safe_dump(small), encoding="utf-8")
    complete = tmp_path / "complete"
    assert run_cli("generate", "--config", config, "--out", complete, "--quiet")[0] == 0
    limit = (complete / dataset_files.ANNOTATIONS).stat().st_size - 1

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails (EFBIG), as on a full disk
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "ds"
    result = subprocess.run([sys.executable, "-m", "generator", "generate", "--config", str(config), "--out", str(out),
                             "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=600, preexec_fn=limited)
    assert_one_line_error(result.returncode, result.stderr)
    assert not (out / dataset_files.ANNOTATIONS).exists() and not list(out.rglob(".*.tmp*"))
    finished = [d for d in (out / "scenes").iterdir() if not d.name.endswith(dataset_files.PARTIAL_SUFFIX)]
    assert finished  # the limit lets scenes through: the failure comes at the end
    for scene in finished:
        for path in scene.iterdir():
            if path.name != dataset_files.SCENE_TIMING:
                assert path.read_bytes() == (complete / "scenes" / scene.name / path.name).read_bytes()
    # with room again, the same command finishes the run
    assert run_cli("generate", "--config", config, "--out", out, "--quiet")[0] == 0
    assert validate_dataset(out) == []
    assert (out / dataset_files.ANNOTATIONS).read_bytes() == (complete / dataset_files.ANNOTATIONS).read_bytes()


# --- small ones -------------------------------------------------------------------------------------

def test_a_binary_config_file_is_one_line(tmp_path):
    config = tmp_path / "binary.yaml"
    config.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x00")
    assert_one_line_error(*run_cli("generate", "--config", config, "--out", tmp_path / "ds"), "not a text file")


def test_missing_keypoint_sigmas_file_is_one_line(small_dataset, tmp_path):
    gt = small_dataset / dataset_files.ANNOTATIONS
    assert_one_line_error(*run_cli("evaluate", "--gt", gt, "--pred", gt, "--iou-type", "keypoints",
                                   "--kpt-sigmas", tmp_path / "missing.yaml"), "--kpt-sigmas", "not found")


def test_a_zero_keypoint_sigma_is_one_line_naming_the_sigmas_file(small_dataset, tmp_path):
    gt = small_dataset / dataset_files.ANNOTATIONS
    name = read_json(gt)["categories"][0]["name"]
    sigmas = tmp_path / "sigmas.yaml"
    sigmas.write_text(f"{name}: 0\n", encoding="utf-8")
    code, stderr = run_cli("evaluate", "--gt", gt, "--pred", gt, "--iou-type", "keypoints", "--kpt-sigmas", sigmas)
    assert_one_line_error(code, stderr, f"{sigmas}: --kpt-sigmas: {name}: a sigma is a finite number > 0")


def test_help_lists_no_internal_command():
    result = subprocess.run([sys.executable, "-m", "generator", "--help"], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0 and "worker" not in result.stdout and "SUPPRESS" not in result.stdout
    assert "generate" in result.stdout and "validate" in result.stdout


# --- property tests ---------------------------------------------------------------------------------

EXTREMES = st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e-12, 1e9, -1e308, 2.5])
NUMERIC_KEYS = [("camera", "cx"), ("camera", "cy"), ("camera", "fx"), ("camera", "clip_start_m"), ("camera", "clip_end_m"),
                ("camera", "look_at_jitter_m"), ("objects", "spawn_gap_m"), ("bin", "roughness"), ("bin", "height_m"),
                ("physics", "friction"), ("physics", "settle_linear_speed"), ("render", "clamp_indirect"),
                ("labels", "fragment_min_fraction"), ("labels", "keypoint_depth_tol_m")]
RANGE_KEYS = [("camera", "distance_m"), ("camera", "azimuth_deg"), ("camera", "elevation_deg"),
              ("lighting", "area_power_w"), ("lighting", "area_size_m"), ("lighting", "hdri_strength")]


def _finite_everywhere(value) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite_everywhere(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite_everywhere(v) for v in value)
    return True


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(st.tuples(st.sampled_from(NUMERIC_KEYS), EXTREMES),
                          st.tuples(st.sampled_from(RANGE_KEYS), st.tuples(EXTREMES, EXTREMES)),
                          st.tuples(st.just(("objects", "classes")), st.dictionaries(
                              st.sampled_from(["box", "can", "mug"]), EXTREMES, min_size=1))), max_size=4))
def test_random_extreme_configs_are_refused_in_one_line_or_fully_finite(changes):
    from generator.errors import ConfigError
    from generator.config import validate
    from generator.library import resolve

    raw: dict = {}
    for (section, key), value in changes:
        raw.setdefault(section, {})[key] = list(value) if isinstance(value, tuple) else value
    try:
        config = validate(raw, "random.yaml")
        resolve(config, "random.yaml")
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("random.yaml: ")
        return
    data = config.model_dump()
    assert _finite_everywhere(data)
    cam = config.camera
    assert config.camera.distance_m[0] > cam.clip_start_m and cam.clip_end_m > cam.distance_m[1]
    assert min(config.lighting.area_power_w) > 0 and sum(config.objects.classes.values()) > 0


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.sampled_from([k for k in NUMERIC_KEYS if k[0] in ("camera", "objects", "physics")]),
                                  EXTREMES), min_size=1, max_size=2))
def test_a_random_config_either_fails_in_one_line_or_gives_a_valid_dataset(tmp_path, changes):
    raw = {**SMALL, "dataset": {**SMALL["dataset"], "scenes": 1}, "camera": {**SMALL["camera"], "width": 32, "height": 24}}
    raw = json.loads(json.dumps(raw))
    for (section, key), value in changes:
        raw.setdefault(section, {})[key] = value
    config = Path(tempfile.mkdtemp(dir=tmp_path)) / "random.yaml"
    config.write_text(yaml.safe_dump(raw), encoding="utf-8")
    out = config.with_name("ds")
    code, stderr = run_cli("generate", "--config", config, "--out", out, "--quiet")
    if code:
        assert_one_line_error(code, stderr)
    else:
        assert validate_dataset(out) == []


DAMAGE = st.sampled_from(["flip", "truncate", "delete", "empty"])


# The reading commands are pure Python: a damaged dataset reads the same whichever Blender made it.
@pytest.mark.one_wheel
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_datasets_never_crash_a_command(small_dataset, tmp_path, data):
    files = sorted(p.relative_to(small_dataset) for p in small_dataset.rglob("*") if p.is_file())
    target = Path(tempfile.mkdtemp(dir=tmp_path)) / "ds"  # a fresh folder per example
    shutil.copytree(small_dataset, target)
    for _ in range(data.draw(st.integers(1, 3))):
        path = target / data.draw(st.sampled_from(files))
        if not path.exists():
            continue
        damage = data.draw(DAMAGE)
        if damage == "delete":
            path.unlink()
        elif damage == "empty":
            path.write_bytes(b"")
        elif damage == "truncate":
            path.write_bytes(path.read_bytes()[: data.draw(st.integers(0, max(0, path.stat().st_size - 1)))])
        else:
            content = bytearray(path.read_bytes())
            if content:
                index = data.draw(st.integers(0, len(content) - 1))
                content[index] ^= 1 << data.draw(st.integers(0, 7))
                path.write_bytes(bytes(content))
    problems = validate_dataset(target)  # never raises
    assert isinstance(problems, list)
    for command in (("validate", target), ("preview", target, "--out", target.with_name(target.name + "_pv")),
                    ("report", target, "--out", target.with_name(target.name + "_rep")),
                    ("export", target, target.with_name(target.name + "_bop"))):
        code, stderr = run_cli(*command)
        assert "Traceback" not in stderr
        if code:
            assert len(stderr.strip().splitlines()) == 1, stderr
        elif command[0] == "validate":
            assert not problems


# --- predictions evaluate must refuse -------------------------------------------------------------

def _perfect_predictions(coco: dict, field: str) -> list[dict]:
    return [{"image_id": a["image_id"], "category_id": a["category_id"], "score": 1.0, field: a[field]}
            for a in coco["annotations"]]


@pytest.mark.parametrize("iou_type, field, damage, expected", [
    ("segm", "segmentation", lambda p: p.update(score=math.nan), "not valid JSON"),  # NaN cannot reach a score
    ("segm", "segmentation", lambda p: p.update(segmentation={"size": p["segmentation"]["size"], "counts": "0Z9k"}),
     "counts do not cover the image"),
    ("segm", "segmentation", lambda p: p.update(segmentation={"size": [3, 3], "counts": [9]}), "is not the image's"),
    ("bbox", "bbox", lambda p: p.update(bbox=[0, 0, -4, 2]), "bbox must be"),
    ("keypoints", "keypoints", lambda p: p.update(image_id=999999), "unknown image_id"),
    ("keypoints", "keypoints", lambda p: p.update(keypoints=p["keypoints"][:-3]), "keypoints must be"),
])
def test_malformed_predictions_are_refused_in_one_line(small_dataset, tmp_path, iou_type, field, damage, expected):
    coco = read_json(small_dataset / dataset_files.ANNOTATIONS)
    predictions = _perfect_predictions(coco, field)
    damage(predictions[0])
    path = tmp_path / "pred.json"
    path.write_text(json.dumps(predictions), encoding="utf-8")
    assert_one_line_error(*run_cli("evaluate", "--gt", small_dataset / dataset_files.ANNOTATIONS, "--pred", path,
                                   "--iou-type", iou_type), expected)


def test_a_nan_score_is_refused_through_the_api_too(small_dataset):
    from generator.evaluate.metrics import EvaluationError, evaluate

    coco = read_json(small_dataset / dataset_files.ANNOTATIONS)
    predictions = _perfect_predictions(coco, "segmentation")
    predictions[0]["score"] = math.nan
    with pytest.raises(EvaluationError, match="score must be a finite number"):
        evaluate(coco, predictions, "segm")


def test_absurd_prediction_files_and_non_finite_poses_are_one_line(small_dataset, tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 2_000_000, encoding="utf-8")
    gt = small_dataset / dataset_files.ANNOTATIONS
    assert_one_line_error(*run_cli("evaluate", "--gt", gt, "--pred", deep), "not valid JSON")
    coco = read_json(gt)
    poses = [{"annotation_id": a["id"], "R": a["pose"]["R"], "t": a["pose"]["t"]} for a in coco["annotations"]]
    poses[0]["t"] = [0.0, "x", 1.0]
    (tmp_path / "poses.json").write_text(json.dumps(poses), encoding="utf-8")
    assert_one_line_error(*run_cli("evaluate-poses", "--dataset", small_dataset, "--pred", tmp_path / "poses.json"),
                          "R must be 3x3 and t 3 finite numbers")


JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-5, 10**6), st.floats(allow_nan=False, allow_infinity=False),
                         st.text(max_size=8))
JSON_VALUES = st.recursive(JSON_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                                 st.dictionaries(st.text(max_size=6), inner, max_size=5)),
                           max_leaves=20)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_malformed_predictions_never_crash_evaluate(small_dataset, data):
    """Perfect predictions with random fields replaced by random JSON: refused with EvaluationError,
    or scored in [0, 1] (or -1 where a subset is empty)."""
    from generator.evaluate.metrics import EvaluationError, evaluate
    from generator.evaluate.poses import keypoint_ap, keypoint_sigmas

    coco = read_json(small_dataset / dataset_files.ANNOTATIONS)
    iou_type = data.draw(st.sampled_from(["segm", "bbox", "keypoints"]))
    field = {"segm": "segmentation", "bbox": "bbox", "keypoints": "keypoints"}[iou_type]
    predictions = _perfect_predictions(coco, field)
    for _ in range(data.draw(st.integers(1, 3))):
        index = data.draw(st.integers(0, len(predictions) - 1))
        key = data.draw(st.sampled_from(["image_id", "category_id", "score", field]))
        predictions[index][key] = data.draw(JSON_VALUES)
    try:
        if iou_type == "keypoints":
            result = keypoint_ap(coco, predictions, keypoint_sigmas(coco))
            figures = [result["AP"], *result["per_category"].values()]
        else:
            result = evaluate(coco, predictions, iou_type)
            figures = list(result["coco"].values())
    except EvaluationError as exc:
        assert "\n" not in str(exc)
        return
    assert all(v == -1 or 0 <= v <= 1 for v in figures if isinstance(v, float)), figures


def test_an_authored_blend_never_runs_its_embedded_scripts(tmp_path):
    """A scene template whose registered text block writes a file: Blender runs it for a user who
    turned auto-run on; binsynth's loader does not."""
    import bpy

    from generator.blender import compat

    marker = tmp_path / "ran.txt"
    bpy.ops.wm.read_factory_settings(use_empty=True)
    text = bpy.data.texts.new("template_script.py")
    text.write(f"open({str(marker)!r}, 'w').write('ran')\n")
    text.use_module = True  # "Register": run when the file is loaded, if scripts may run
    blend = tmp_path / "with_script.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    preferences = bpy.context.preferences.filepaths
    try:
        preferences.use_scripts_auto_execute = True
        bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False, use_scripts=True)
        assert marker.read_text(encoding="utf-8") == "ran"  # the control: the script does run when allowed
        marker.unlink()
        compat.open_blend(str(blend))
        assert not marker.exists()
    finally:
        preferences.use_scripts_auto_execute = False
        bpy.ops.wm.read_factory_settings(use_empty=True)
