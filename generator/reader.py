"""Reading a generated dataset back."""

from __future__ import annotations

from pathlib import Path

from generator.io import dataset_files


def load_dataset_config(root: Path):
    """The dataset's saved config (tools that rebuild meshes from the recipes, such as the BOP
    export and ADD, resolve it to its library)."""
    from generator.config import load_config

    return load_config(Path(root) / dataset_files.CONFIG)
