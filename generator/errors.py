"""The one-line errors binsynth reports to the user. Imports nothing from ``generator``."""

from __future__ import annotations


class ConfigError(ValueError):
    """A config problem, phrased as one line for the user."""


class MeshError(ConfigError):
    """A mesh file that cannot be used as it is; the message is one line naming the file."""


class OutputError(RuntimeError):
    """The output directory cannot be used."""


class DatasetError(RuntimeError):
    """A dataset that cannot be read (a file missing or damaged, a path leaving it), or shards that
    cannot be merged; the message is one line naming the file."""
