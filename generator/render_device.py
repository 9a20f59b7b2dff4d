"""Which device Cycles renders on (``render.device``): the decision alone, on the list of compute
devices Cycles reports; ``generator.blender.devices`` reads that list and applies the choice."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from generator.errors import ConfigError

# Cycles' compute backends (its ``compute_device_type`` names), best first. OptiX and CUDA list the
# same NVIDIA cards, OptiX tracing on their RT cores; Metal is Apple's only one, so its place after
# the others never decides anything.
GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")


@dataclass(frozen=True)
class RenderDevice:
    device: str  # Cycles' scene.cycles.device: "CPU" or "GPU"
    backend: str | None = None  # one of GPU_BACKENDS, None on the CPU
    names: tuple[str, ...] = ()  # the GPUs enabled, as Cycles names them

    def record(self) -> dict:
        """What an image record says rendered it (docs/labels.md)."""
        return {"device": self.device, "backend": self.backend}

    def run_record(self) -> dict:
        """What run.json says rendered the run: the record and the GPUs' names."""
        return {**self.record(), "devices": list(self.names)}


CPU = RenderDevice("CPU")


def choose(requested: str, listed: Iterable[tuple[str, str]]) -> RenderDevice:
    """The device for ``render.device`` ``requested`` (auto, cpu or gpu), given the (backend, name)
    of every GPU Cycles lists: every GPU of the best backend, or the CPU. ``gpu`` with none listed
    is a ``ConfigError``."""
    if requested not in ("auto", "cpu", "gpu"):
        raise ConfigError(f"render.device {requested!r}: expected auto, cpu or gpu")
    if requested == "cpu":
        return CPU
    listed = list(listed)
    for backend in GPU_BACKENDS:
        names = tuple(name for kind, name in listed if kind == backend)
        if names:
            return RenderDevice("GPU", backend, names)
    if requested == "gpu":
        raise ConfigError("render.device is gpu but Cycles lists no GPU here (OptiX, CUDA, HIP, oneAPI or Metal): "
                          "set render.device to auto or cpu, or run where a GPU and its driver are")
    return CPU
