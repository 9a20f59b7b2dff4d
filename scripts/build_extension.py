"""Build the Blender extension zip: the add-on, the generator package and its data, and the
dependency wheels listed in the manifest (Blender installs them when the zip is installed).

    .venv/bin/python scripts/build_extension.py [--out dist/binsynth-0.1.0.zip] [--platform manylinux_2_28_x86_64 ...]

Wheels are downloaded for CPython 3.11 (Blender 4.2-5.0) and each ``--platform`` (default: Linux
x86-64). ``bpy`` and ``numpy`` are left out: Blender is bpy and bundles numpy.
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


def download_wheels(folder: Path, platforms: list[str]) -> list[Path]:
    for platform in platforms:
        subprocess.run([sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:", "--python-version", "3.11",
                        "--implementation", "cp", "--platform", platform, "--dest", str(folder), *dependencies()],
                       check=True)
    wheels = sorted(folder.glob("*.whl"))
    return [w for w in wheels if not re.match(r"(numpy|bpy)-", w.name)]


def manifest_with_wheels(wheels: list[Path]) -> str:
    text = (REPO / "blender_addon" / "blender_manifest.toml").read_text(encoding="utf-8")
    listed = ",\n".join(f'  "./wheels/{w.name}"' for w in wheels)
    return re.sub(r"(?m)^wheels = \[\]$", f"wheels = [\n{listed}\n]" if wheels else "wheels = []", text)


def build(out: Path, platforms: list[str], with_wheels: bool) -> Path:
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        wheels = download_wheels(Path(scratch), platforms) if with_wheels else []
        partial = out.with_name(out.name + ".partial")
        with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("blender_manifest.toml", manifest_with_wheels(wheels))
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
    parser.add_argument("--platform", action="append", help="wheel platform tag (repeatable)")
    parser.add_argument("--no-wheels", action="store_true")
    args = parser.parse_args()
    path = build(args.out, args.platform or ["manylinux_2_28_x86_64"], not args.no_wheels)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
