"""Locations of the data that ships with the source tree."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
TEMPLATES_DIR = REPO_ROOT / "templates"
RENDER_CONFIGS_DIR = REPO_ROOT / "render_configs"
