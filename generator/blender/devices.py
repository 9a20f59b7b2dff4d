"""Cycles' compute devices: the GPUs it lists on this machine (read once per process) and enabling
the device ``generator.render_device.choose`` picks. The same calls on Blender 4.5 and 5.0 (read in
both wheels' cycles/properties.py): ``refresh_devices`` and ``get_devices_for_type``; the older
``get_devices`` is deprecated in both and returns None."""

from __future__ import annotations

import functools

import bpy

from generator.blender import compat
from generator.render_device import CPU, GPU_BACKENDS, RenderDevice, choose


def _preferences():
    return bpy.context.preferences.addons["cycles"].preferences


def _refresh(preferences) -> None:
    with compat.silenced_output():  # each backend whose driver library is absent prints a warning
        preferences.refresh_devices()


@functools.cache
def listed_gpus() -> tuple[tuple[str, str], ...]:
    """(backend, name) of every GPU Cycles lists; the hardware does not change while a process runs."""
    preferences = _preferences()
    _refresh(preferences)
    # get_devices_for_type also returns the CPU entry after a backend's GPUs: only the GPUs count
    return tuple((entry.type, entry.name) for backend in GPU_BACKENDS
                 for entry in preferences.get_devices_for_type(backend) if entry.type == backend)


def select(requested: str) -> RenderDevice:
    """The device ``render.device`` ``requested`` renders on here (``ConfigError`` for a gpu there is not)."""
    if requested == "cpu":  # never touch the GPU drivers of a machine told to use the CPU
        return CPU
    return choose(requested, listed_gpus())


def apply(scene, device: RenderDevice) -> None:
    """Render ``scene`` on ``device``: on a GPU, every device of its backend and not the CPU as well
    (a mixed render's noise would depend on how the tiles fell between them)."""
    scene.cycles.device = device.device
    if device.backend is None:
        return
    preferences = _preferences()
    preferences.compute_device_type = device.backend
    _refresh(preferences)  # the factory reset before each scene empties the device list
    for entry in preferences.devices:
        entry.use = entry.type == device.backend
