"""Command line: ``python -m generator <command>`` or ``blender -b -P blender_entry.py -- <command>``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from generator.config import ConfigError, describe_defaults, load_config
from generator.records import SceneError
from generator.writers.layout import OutputError


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="binsynth", description="Synthetic bin-picking datasets from Blender.")
    sub = parser.add_subparsers(dest="command", required=True)

    gen = sub.add_parser("generate", help="render a dataset from a YAML config")
    gen.add_argument("--config", required=True, type=Path, help="YAML file (see render_configs/)")
    gen.add_argument("--out", required=True, type=Path, help="output directory (must be new or empty)")
    gen.add_argument("--scenes", type=int, help="override dataset.scenes")
    gen.add_argument("--views", type=int, help="override dataset.views_per_scene")
    gen.add_argument("--seed", type=int, help="override dataset.seed")
    gen.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                     help="override any config field (YAML value), repeatable")
    gen.add_argument("--overwrite", action="store_true", help="replace an existing binsynth dataset in --out")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")

    sub.add_parser("config-docs", help="print every config field with its default and meaning")
    return parser


def _generate(args) -> int:
    overrides = list(args.overrides)
    for flag, key in ((args.scenes, "dataset.scenes"), (args.views, "dataset.views_per_scene"),
                      (args.seed, "dataset.seed")):
        if flag is not None:
            overrides.append(f"{key}={flag}")
    config = load_config(args.config, overrides)

    from tqdm import tqdm

    from generator import pipeline

    total = config.dataset.scenes * config.dataset.views_per_scene
    with tqdm(total=total, unit="view", desc="binsynth", disable=args.quiet, file=sys.stderr,
              dynamic_ncols=True) as bar:
        def on_view(scene_id: int, view_id: int) -> None:
            bar.set_postfix_str(f"scene {scene_id + 1}/{config.dataset.scenes} view {view_id + 1}")
            bar.update(1)

        summary = pipeline.generate(config, args.out, overwrite=args.overwrite, on_view=on_view)
    print(f"wrote {summary.scenes} scenes, {summary.images} images, {summary.annotations} annotations "
          f"to {summary.out_dir} ({summary.removed_objects} objects left the bin and were removed)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "generate":
            return _generate(args)
        print(describe_defaults())
        return 0
    except ConfigError as exc:
        print(f"binsynth: config error: {exc}", file=sys.stderr)
        return 2
    except (OutputError, SceneError) as exc:
        print(f"binsynth: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("binsynth: interrupted; finished scenes are kept, the partial one is not", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
