"""Build the Blender extension zip: the add-on, the generator package and its data, and the
dependency wheels listed in the manifest (Blender installs them when the zip is installed).

    .venv/bin/python scripts/build_extension.py [--out dist/binsynth-0.1.0.zip] [--platform manylinux_2_28_x86_64 ...]

Wheels are downloaded for CPython 3.11 (Blender 4.2-5.0) and the ``--platform`` tags of one OS
(default: Linux x86-64; build one zip per OS). ``bpy`` and ``numpy`` are left out: Blender is bpy and bundles numpy.
``--no-wheels`` builds the zip without downloading (for checks; such a zip needs the
dependencies installed by hand).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PROVIDED_BY_BLENDER = {"bpy", "numpy"}
DATA_DIRS = ("generator", "templates", "assets", "render_configs")


def dependencies() -> list[str]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return [d for d in project["dependencies"] if re.split(r"[=<>~!\[ ]", d, maxsplit=1)[0].lower() not in PROVIDED_BY_BLENDER]


LINUX_X64 = ["manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"]  # what Blender 4.2+ runs on


def download_wheels(folder: Path, platforms: list[str]) -> list[Path]:
    """One pip run over all the tags: a wheel built for any of them will do."""
    tags = [arg for platform in platforms for arg in ("--platform", platform)]
    subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:", "--python-version", "3.11",
                    "--implementation", "cp", *tags, "--dest", str(folder), *dependencies()], check=True)
    wheels = sorted(folder.glob("*.whl"))
    return [w for w in wheels if not re.match(r"(numpy|bpy)-", w.name)]


BLENDER_PLATFORMS = {"manylinux": "linux-x64", "macosx": "macos-arm64", "win_amd64": "windows-x64"}


def manifest_with_wheels(wheels: list[Path], platforms: list[str]) -> str:
    """The manifest with its wheels listed and, since wheels are binary, the one platform they are for."""
    text = (REPO / "blender_addon" / "blender_manifest.toml").read_text(encoding="utf-8")
    if not wheels:
        return text
    listed = ",\n".join(f'  "./wheels/{w.name}"' for w in wheels)
    text = re.sub(r"(?m)^wheels = \[\]$", f"wheels = [\n{listed}\n]", text)
    blender = sorted({name for prefix, name in BLENDER_PLATFORMS.items() if any(p.startswith(prefix) for p in platforms)})
    return text.replace("\n[permissions]", f'platforms = {blender!r}\n\n[permissions]'.replace("'", '"'))


def build(out: Path, platforms: list[str], with_wheels: bool) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        wheels = download_wheels(Path(scratch), platforms) if with_wheels else []
        partial = out.with_name(out.name + ".partial")
        with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("blender_manifest.toml", manifest_with_wheels(wheels, platforms))
            for path in sorted((REPO / "blender_addon").glob("*.py")):
                archive.write(path, path.name)
            archive.write(REPO / "blender_entry.py", "blender_entry.py")
            for folder in DATA_DIRS:
                for path in sorted((REPO / folder).rglob("*")):
                    if path.is_file() and "__pycache__" not in path.parts:
                        archive.write(path, str(path.relative_to(REPO)))
            for wheel in wheels:
                archive.write(wheel, f"wheels/{wheel.name}")
        partial.replace(out)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "dist" / "binsynth-0.1.0.zip")
    parser.add_argument("--platform", action="append", help="wheel platform tags, all of one OS (repeatable; "
                                                              "default: Linux x86-64)")
    parser.add_argument("--no-wheels", action="store_true")
    args = parser.parse_args()
    path = build(args.out, args.platform or LINUX_X64, not args.no_wheels)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
