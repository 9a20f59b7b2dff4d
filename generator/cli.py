"""Command line: ``python -m generator <command>`` or ``blender -b --factory-startup -P blender_entry.py -- <command>``."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from generator.errors import ConfigError
from generator.config import describe_defaults, load_config
from generator.library import resolve
from generator.backend import SceneError
from generator.errors import DatasetError, OutputError
from generator.io.dataset_files import Shard, check_output
from generator.reader import DatasetReader


# commands that read datasets or predictions given to them (they may be damaged or hand-edited)
READS_USER_RECORDS = ("preview", "evaluate", "evaluate-poses", "export", "merge", "report", "validate")


class UsageError(ValueError):
    """Bad files or arguments given to a command."""


# Every command's outputs (as the command line spells them) and the inputs it reads (argument
# names), with what an input is called: each output goes through the one output-safety check
# (dataset_files.check_output) before any work.
OUTPUTS = {
    "generate": (("--out",), ("config",), "an input"),
    "preview": (("--out",), ("dataset",), "an input"),
    "report": (("--out",), ("dataset",), "an input"),
    "export": (("OUT",), ("dataset",), "an input"),
    "merge": (("OUT",), ("shards",), "a shard"),
    "evaluate": (("--out",), ("gt", "pred", "kpt_sigmas"), "an input"),
    "evaluate-poses": (("--out",), ("dataset", "pred"), "an input"),
    "evaluate-grasps": (("--out",), ("dataset", "pred"), "an input"),
    "fit": (("--ply", "--json"), ("mesh",), "an input"),
    "ray-submit": (("--out", "--merge"), ("config",), "an input"),
}
OUTPUT_IN_DATASET = ("preview", "report")  # their folder may be a new one directly in the dataset (the default)


def _check_outputs(args) -> None:
    outputs, inputs, what = OUTPUTS.get(args.command, ((), (), ""))
    values = [getattr(args, name) for name in inputs]
    reads = [Path(p) for v in values for p in (v if isinstance(v, list) else [v]) if p is not None]
    for spelled in outputs:
        out = getattr(args, spelled.lstrip("-").lower())
        if out is not None:
            check_output(out, reads, what, args.dataset if args.command in OUTPUT_IN_DATASET else None, spelled)


class Terminated(BaseException):
    """SIGTERM, raised in the main thread like KeyboardInterrupt for SIGINT, so that every finally-block
    and context manager on the way out cleans up (scratch folders, staging folders, worker processes).
    Not an Exception: no ``except Exception`` may swallow it."""


# exit status of a command stopped by a signal: 128 + the signal's number, as a shell reports it
SIGNAL_EXIT = {signal.SIGTERM: 128 + signal.SIGTERM, signal.SIGINT: 128 + signal.SIGINT}


@contextlib.contextmanager
def _signals_raise():
    """While a command runs, SIGTERM raises Terminated and SIGINT KeyboardInterrupt. A second signal
    during the clean-up is ignored, so that the clean-up finishes; a signal its parent process left
    ignored (nohup, a background job) stays ignored."""
    if threading.current_thread() is not threading.main_thread():  # signal.signal works only there
        yield
        return

    def stop(signum, _frame):
        for s in previous:
            signal.signal(s, signal.SIG_IGN)
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    previous = {s: signal.getsignal(s) for s in SIGNAL_EXIT if signal.getsignal(s) is not signal.SIG_IGN}
    for s in previous:
        signal.signal(s, stop)
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="binsynth", description="Synthetic bin-picking datasets from Blender.")
    # the metavar lists the public commands: the internal 'worker' stays out of --help
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")

    gen = sub.add_parser("generate", help="render a dataset from a YAML config")
    gen.add_argument("--config", required=True, type=Path, help="YAML file (see render_configs/)")
    gen.add_argument("--out", required=True, type=Path, help="output directory: new, empty, or an interrupted run of this same command")
    gen.add_argument("--scenes", type=int, help="override dataset.scenes")
    gen.add_argument("--views", type=int, help="override dataset.views_per_scene")
    gen.add_argument("--seed", type=int, help="override dataset.seed")
    gen.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                     help="override any config field (YAML value), repeatable")
    gen.add_argument("--shard", default="0/1", metavar="I/N",
                     help="generate only shard I of N (scenes whose index is I modulo N); default 0/1")
    gen.add_argument("--workers", type=int, default=1, help="Blender processes to run on this machine (default 1)")
    gen.add_argument("--overwrite", action="store_true", help="replace an existing binsynth dataset in --out")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")

    preview = sub.add_parser("preview", help="overlay PNGs of the labels per view, and a contact sheet")
    preview.add_argument("dataset", type=Path, help="a generated dataset directory")
    preview.add_argument("--out", type=Path, help="where to write (default: DATASET/previews)")
    preview.add_argument("--superquadrics", action="store_true", help="also draw the superquadric parts")

    ev = sub.add_parser("evaluate", help="COCO AP/AR per difficulty and layer, layout-weighted score")
    ev.add_argument("--gt", required=True, type=Path, help="a dataset's annotations.json")
    ev.add_argument("--pred", required=True, type=Path, help="predictions in the COCO results format")
    ev.add_argument("--iou-type", choices=("segm", "bbox", "keypoints"), default="segm",
                    help="keypoints: OKS AP per class with the sigmas of --kpt-sigmas")
    ev.add_argument("--kpt-sigmas", type=Path, help="YAML: class name -> one sigma or a list per keypoint "
                                                     "(default 0.05 for every keypoint)")
    ev.add_argument("--out", type=Path, help="also write the figures as JSON here")

    worker = sub.add_parser("worker")  # internal: one process of --workers (no help: left out of --help)
    worker.add_argument("--out", required=True, type=Path)
    worker.add_argument("--scenes", required=True)
    worker.add_argument("--threads", type=int, default=0)

    ev_pose = sub.add_parser("evaluate-poses", help="ADD / ADD-S accuracy of 6D pose predictions")
    ev_pose.add_argument("--dataset", required=True, type=Path, help="the dataset directory (for the models)")
    ev_pose.add_argument("--pred", required=True, type=Path, help="JSON list of {annotation_id, R, t}")
    ev_pose.add_argument("--out", type=Path, help="also write the figures as JSON here")

    from generator.exports import EXPORTERS

    export = sub.add_parser("export", help="write a dataset in another format "
                                           f"({', '.join(e.title for e in EXPORTERS.values())})")
    export.add_argument("dataset", type=Path)
    export.add_argument("out", type=Path, help="new output directory")
    export.add_argument("--format", choices=tuple(EXPORTERS), default="bop")
    export.add_argument("--depth", choices=("ground_truth", "sensor"), default="ground_truth",
                        help="which depth fills BOP's depth/ and MetaGraspNet's npz depth: the render's ground "
                             "truth or the simulated sensor's (datasets generated with sensor.depth.model set)")
    export.add_argument("--category-ids", choices=("binsynth", "metagraspnet"), default="binsynth",
                        help="MetaGraspNet only: binsynth's category ids or theirs (docs/exports.md#category-ids)")

    ev_grasp = sub.add_parser("evaluate-grasps", help="success rate of suction and parallel-jaw grasp predictions")
    ev_grasp.add_argument("--dataset", required=True, type=Path, help="a dataset generated with grasps.enabled")
    ev_grasp.add_argument("--pred", required=True, type=Path,
                          help="JSON list of {image_id, type: suction, pixel: [u, v], score} or "
                               "{image_id, type: parallel_jaw, rect: [cx, cy, angle_deg, width, height], score}")
    ev_grasp.add_argument("--tau", type=float, default=0.5, help="ground-truth grasps count from this score (default 0.5)")
    ev_grasp.add_argument("--out", type=Path, help="also write the figures as JSON here")

    fit = sub.add_parser("fit", help="fit superquadric parts to one mesh (or mesh class) and print them")
    fit.add_argument("mesh", help="a mesh file (OBJ, PLY, STL, glTF/GLB) or a mesh class name such as 025_mug")
    fit.add_argument("--units", choices=("m", "cm", "mm"), default="m", help="units of the mesh file")
    fit.add_argument("--max-parts", type=int, default=6, help="at most this many parts")
    fit.add_argument("--min-volume-share", type=float, default=0.03, help="drop convex parts smaller than this share")
    fit.add_argument("--ply", type=Path, help="write the fitted shapes as one PLY mesh (metres, mesh file frame)")
    fit.add_argument("--json", type=Path, help="write parts and quality as JSON")

    merge = sub.add_parser("merge", help="merge shard outputs of one config into one dataset")
    merge.add_argument("out", type=Path, help="new output directory")
    merge.add_argument("shards", type=Path, nargs="+", help="shard output directories")

    cluster = sub.add_parser("ray-submit", help="run a config's shards as tasks on a Ray cluster, then merge")
    cluster.add_argument("--config", required=True, type=Path)
    cluster.add_argument("--out", required=True, type=Path, help="shared directory for the shard outputs")
    cluster.add_argument("--num-shards", required=True, type=int)
    cluster.add_argument("--address", help="Ray cluster address ('auto' to join the local one); "
                                           "default: start a Ray instance on this machine")
    cluster.add_argument("--retries", type=int, default=2, help="retries per failed shard (default 2)")
    cluster.add_argument("--cpus-per-shard", type=float, default=2.0)
    cluster.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE")
    cluster.add_argument("--merge", type=Path, help="merge the finished shards into this new directory")

    report = sub.add_parser("report", help="one HTML page with plots of a dataset")
    report.add_argument("dataset", type=Path)
    report.add_argument("--out", type=Path, help="where to write (default: DATASET/report)")

    check = sub.add_parser("validate", help="check a dataset's files, ids and label invariants")
    check.add_argument("dataset", type=Path)

    sub.add_parser("config-docs", help="print every config field with its default and meaning")
    return parser


def _worker(args) -> int:
    from generator import pipeline
    from generator.blender import backend
    from generator.workers import PROGRESS_PREFIX

    config = load_config(args.out / "config.yaml")
    library = resolve(config, str(args.out / "config.yaml"))
    if args.threads and not config.render.threads:
        config = config.model_copy(update={"render": config.render.model_copy(update={"threads": args.threads})})
    print(f"binsynth-blender {backend.blender_version()}", flush=True)

    def on_view(scene_id: int, view_id: int) -> None:
        print(f"{PROGRESS_PREFIX}{scene_id} {view_id}", flush=True)

    pipeline.generate_scenes(config, library, backend, args.out, [int(i) for i in args.scenes.split(",")],
                             pipeline.StageTimes(), on_view)
    return 0


def _evaluate_poses(args) -> int:
    from generator.evaluate.metrics import EvaluationError
    from generator.evaluate.poses import model_points, pose_accuracy
    from generator.io import atomic

    dataset = DatasetReader(args.dataset)
    gt = _read_dataset(dataset)
    predictions = _read_json(args.pred, "pose predictions")
    try:
        result = pose_accuracy(gt, predictions, model_points(dataset))
    except EvaluationError as exc:
        raise UsageError(f"{args.pred}: {exc}") from None
    print(f"ADD < 0.1 d: {result['ADD_accuracy_0.1d']:.4f}  ADD-S < 0.1 d: {result['ADD-S_accuracy_0.1d']:.4f}  "
          f"over {result['objects']} objects")
    if args.out:
        atomic.write_json(args.out, result)
    return 0


def _export(args) -> int:
    if not (args.dataset / "annotations.json").is_file():
        raise UsageError(f"{args.dataset}: not a finished binsynth dataset (annotations.json missing)")
    from generator.exports import EXPORTERS

    exporter = EXPORTERS[args.format]
    if args.category_ids != "binsynth" and "category_ids" not in exporter.options:
        raise UsageError(f"--category-ids {args.category_ids} applies to --format metagraspnet only")
    counts = exporter.export(args.dataset, args.out, args.depth, **{name: getattr(args, name) for name in exporter.options})
    print(f"wrote {exporter.title}: {', '.join(f'{n} {what}' for what, n in counts.items())} to {args.out}")
    return 0


def _evaluate_grasps(args) -> int:
    from generator.evaluate.metrics import EvaluationError
    from generator.grasps.evaluate import evaluate_grasps, format_grasp_table
    from generator.io import atomic

    dataset = DatasetReader(args.dataset)
    _read_dataset(dataset)
    predictions = _read_json(args.pred, "grasp predictions")
    try:
        result = evaluate_grasps(dataset, predictions, args.tau, dataset.config.grasps.suction_radius_m)
    except EvaluationError as exc:
        raise UsageError(f"{args.pred}: {exc}") from None
    except (KeyError, TypeError, IndexError, ValueError) as exc:  # damaged or hand-edited records
        raise UsageError(f"evaluate-grasps: malformed input ({type(exc).__name__}: {_one_line(exc)})") from None
    print(format_grasp_table(result))
    if args.out:
        atomic.write_json(args.out, result)
    return 0


def _fit(args) -> int:
    import time

    import numpy as np
    import trimesh
    from scipy.spatial.transform import Rotation

    from generator.geometry import meshes
    from generator.library import object_geometry
    from generator.geometry.superquadric_fit import FitSettings, cached_mesh_fit
    from generator.library.templates import shipped_templates
    from generator.io import atomic

    shipped = shipped_templates()
    if args.mesh in shipped and shipped[args.mesh].mesh is not None:
        mesh, _ = object_geometry.class_mesh(shipped[args.mesh])
    elif args.mesh in shipped:
        raise UsageError(f"{args.mesh} is a procedural class: its superquadric parts are exact, nothing to fit")
    else:
        mesh = meshes.load_object_mesh(Path(args.mesh), args.units)
    if args.max_parts < 1 or not 0 <= args.min_volume_share < 1:
        raise UsageError("--max-parts must be >= 1 and --min-volume-share in [0, 1)")
    settings = FitSettings(max_parts=args.max_parts, min_volume_share=args.min_volume_share)
    start = time.perf_counter()
    fit = cached_mesh_fit(mesh, settings)
    print(f"{args.mesh}: {len(fit.parts)} part(s) in {time.perf_counter() - start:.1f} s "
          f"(cached by mesh content; frame of the mesh file, millimetres)")
    print(f"{'part':>4} {'eps1':>6} {'eps2':>6} {'a_x':>8} {'a_y':>8} {'a_z':>8}   centre (mm)            quaternion (w, x, y, z)")
    for k, part in enumerate(fit.parts):
        x, y, z, w = Rotation.from_matrix(part.R).as_quat()
        quaternion = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
        a = np.asarray(part.scale) * 1000
        print(f"{k:>4} {part.eps1:6.3f} {part.eps2:6.3f} {a[0]:8.2f} {a[1]:8.2f} {a[2]:8.2f}   "
              f"{np.array2string(part.t * 1000, precision=1, suppress_small=True):22s} "
              f"{np.array2string(quaternion, precision=4, suppress_small=True)}")
    print(f"quality: Chamfer-L1 {fit.quality['chamfer_l1_m'] * 1000:.2f} mm, "
          f"95% Hausdorff {fit.quality['hausdorff95_m'] * 1000:.2f} mm")
    if args.ply:
        union = trimesh.util.concatenate([p.mesh() for p in fit.parts])
        atomic.write_bytes(args.ply, union.export(file_type="ply"))
        print(f"wrote {args.ply}")
    if args.json:
        atomic.write_json(args.json, {"parts": [p.to_record() for p in fit.parts], "quality": fit.quality})
        print(f"wrote {args.json}")
    return 0


def _merge(args) -> int:
    from generator.datasets import merge

    result = merge(args.out, args.shards)
    print(f"merged {result['scenes']} scenes from {len(args.shards)} shards into {args.out}")
    if result["missing"]:
        print(f"binsynth: warning: scenes missing from the shards: {result['missing'][:20]}"
              f"{' ...' if len(result['missing']) > 20 else ''}", file=sys.stderr)
    return 0


def _ray_submit(args) -> int:
    from generator.distributed import DistributedError, run_on_ray

    config = load_config(args.config, args.overrides)
    resolve(config, str(args.config))  # refuse a bad config before any cluster work
    if args.num_shards < 1:
        raise UsageError(f"--num-shards {args.num_shards}: must be at least 1")
    # Only gpu asks Ray for one: this machine cannot know what auto finds on the workers, and
    # reserving a GPU for auto would leave CPU-only nodes idle. Each shard's generate probes its node.
    gpus = 1 if config.render.device == "gpu" else 0
    try:
        dirs = run_on_ray(args.config, args.out, args.num_shards, address=args.address, retries=args.retries,
                          cpus_per_shard=args.cpus_per_shard, overrides=args.overrides, gpus_per_shard=gpus,
                          on_done=lambda d: print(f"shard done: {d}", flush=True))
    except DistributedError as exc:
        raise UsageError(str(exc)) from None
    print(f"{len(dirs)} shards finished under {args.out}")
    if args.merge:
        from generator.datasets import merge

        result = merge(args.merge, dirs)
        print(f"merged {result['scenes']} scenes into {args.merge}")
    return 0


def _report(args) -> int:
    from generator.exports.report import write_report

    if not (args.dataset / "annotations.json").is_file():
        raise UsageError(f"{args.dataset}: not a finished binsynth dataset (annotations.json missing)")
    print(f"wrote {write_report(args.dataset, args.out)}")
    return 0


def _validate(args) -> int:
    from generator.datasets import validate_dataset

    problems = validate_dataset(args.dataset)
    for problem in problems:
        print(f"{args.dataset}: {problem}")
    if problems:
        print(f"binsynth: {len(problems)} problem(s) found in {args.dataset}", file=sys.stderr)
        return 1
    print(f"{args.dataset}: valid")
    return 0


def _read_dataset(dataset: DatasetReader) -> dict:
    """The dataset's annotations.json, read before any other of its files."""
    try:
        return dataset.coco
    except DatasetError as exc:
        raise UsageError(f"annotations: {exc}") from None


def _read_json(path: Path, what: str):
    from generator.io.jsonfile import read_json

    try:
        return read_json(path)
    except DatasetError as exc:
        raise UsageError(f"{what}: {exc}") from None


def _read_yaml(path: Path, what: str):
    from generator.io.user_files import read_yaml

    return read_yaml(path, what, error=UsageError)  # bounded, regular, no aliases or repeated keys


def _preview(args) -> int:
    from generator.exports.preview import write_previews

    dataset = DatasetReader(args.dataset)
    _read_dataset(dataset)
    out = args.out or args.dataset / "previews"
    written = write_previews(dataset, out, superquadrics=args.superquadrics)
    print(f"wrote {len(written)} preview images to {out}")
    return 0


def _evaluate(args) -> int:
    from generator.evaluate.metrics import EvaluationError, evaluate, format_table
    from generator.io import atomic

    gt = _read_json(args.gt, "ground truth")
    predictions = _read_json(args.pred, "predictions")
    try:
        if args.iou_type == "keypoints":
            from generator.evaluate.poses import keypoint_ap, keypoint_sigmas

            overrides = _read_yaml(args.kpt_sigmas, "--kpt-sigmas") if args.kpt_sigmas else None
            try:
                sigmas = keypoint_sigmas(gt, overrides)
            except EvaluationError as exc:  # the sigmas file is at fault, not the predictions
                raise UsageError(f"{args.kpt_sigmas}: {exc}") from None
            result = keypoint_ap(gt, predictions, sigmas)
            print(f"keypoint OKS AP {result['AP']:.4f} " + " ".join(
                f"{name}={ap:.3f}" for name, ap in sorted(result["per_category"].items())))
        else:
            result = evaluate(gt, predictions, args.iou_type)
            print(format_table(result))
    except EvaluationError as exc:
        raise UsageError(f"{args.pred}: {exc}") from None
    if args.out:
        atomic.write_json(args.out, result)
    return 0


def _generate(args) -> int:
    overrides = list(args.overrides)
    for flag, key in ((args.scenes, "dataset.scenes"), (args.views, "dataset.views_per_scene"),
                      (args.seed, "dataset.seed")):
        if flag is not None:
            overrides.append(f"{key}={flag}")
    config = load_config(args.config, overrides)
    library = resolve(config, str(args.config))
    try:
        shard = Shard.parse(args.shard)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")

    from tqdm import tqdm

    from generator import pipeline

    total = len(shard.scene_ids(config.dataset.scenes)) * config.dataset.views_per_scene
    bars = []  # created at the first finished view, so a refused output directory prints no bar

    def on_view(scene_id: int, view_id: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, unit="view", desc="binsynth", disable=args.quiet, file=sys.stderr,
                             dynamic_ncols=True))
        bars[0].set_postfix_str(f"scene {scene_id + 1}/{config.dataset.scenes} view {view_id + 1}")
        bars[0].update(1)

    from generator.blender import backend  # imports bpy: only once the inputs are known to be good

    try:
        summary = pipeline.generate(config, library, args.out, backend=backend, overwrite=args.overwrite, shard=shard,
                                    workers=args.workers, on_view=on_view)
    finally:
        for bar in bars:
            bar.close()
    print(f"wrote {summary.scenes} scenes, {summary.images} images, {summary.annotations} annotations "
          f"to {summary.out_dir} ({summary.removed_objects} objects left the bin and were removed)")
    return 0


def _config_docs(args) -> int:
    print(describe_defaults())
    return 0


def main(argv: list[str] | None = None) -> int:
    args = None
    try:
        with _signals_raise():
            args = _parser().parse_args(argv)
            return _run(args)
    except (Terminated, KeyboardInterrupt) as exc:
        number = signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT
        if args is not None and args.command in ("generate", "worker"):
            outcome = "finished scenes are kept: run the same command again to finish"
        else:
            outcome = "the command did not finish: run it again"
        print(f"binsynth: stopped by {signal.Signals(number).name}; {outcome}", file=sys.stderr)
        return SIGNAL_EXIT[number]


def _run(args) -> int:
    commands = {"generate": _generate, "preview": _preview, "evaluate": _evaluate, "evaluate-poses": _evaluate_poses,
                "evaluate-grasps": _evaluate_grasps, "worker": _worker, "export": _export, "fit": _fit,
                "merge": _merge, "ray-submit": _ray_submit, "report": _report, "validate": _validate,
                "config-docs": _config_docs}
    try:
        _check_outputs(args)
        return commands[args.command](args)
    except ConfigError as exc:
        print(f"binsynth: config error: {exc}", file=sys.stderr)
        return 2
    except (OutputError, SceneError, UsageError, DatasetError) as exc:
        print(f"binsynth: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except OSError as exc:  # a disk that is full, a folder not writable, a file that vanished
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"binsynth: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        if args.command not in READS_USER_RECORDS:
            raise  # a bug of binsynth's own: keep its traceback
        # records or predictions of the wrong shape, in files a user hands to the command
        print(f"binsynth: error: {args.command}: malformed input ({type(exc).__name__}: {_one_line(exc)})",
              file=sys.stderr)
        return 1


def _one_line(exc: Exception) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
