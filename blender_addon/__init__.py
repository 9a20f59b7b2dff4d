"""binsynth inside Blender: a sidebar to author bin scenes, preview labels, save configs and launch
batches. A thin skin over the ``generator`` package, so the UI and the headless CLI agree.

Works as a Blender 4.2+ extension (``blender_manifest.toml``; ``make addon`` builds the zip with
the generator and its dependency wheels) and, for development, as a legacy add-on folder: link
or copy ``blender_addon`` into Blender's add-ons folder inside a checkout of the repository.
"""

import os
import sys

bl_info = {  # legacy add-on metadata (the extension reads blender_manifest.toml instead)
    "name": "binsynth",
    "author": "binsynth developers",
    "version": (0, 1, 0),
    "blender": (4, 2, 0),
    "location": "3D Viewport > Sidebar > binsynth",
    "description": "Physically plausible bin-picking datasets with MetaGraspNet-style labels",
    "category": "Import-Export",
}


def _make_generator_importable() -> None:
    """The extension zip carries ``generator/`` beside this file; a checkout has it one level up."""
    here = os.path.dirname(os.path.abspath(__file__))
    for root in (here, os.path.dirname(here)):
        if os.path.isdir(os.path.join(root, "generator")):
            if root not in sys.path:
                sys.path.insert(0, root)
            return
    raise ImportError("binsynth: the generator package is missing next to the add-on")


_make_generator_importable()

import bpy  # noqa: E402

from . import operators, panels, schema_props  # noqa: E402

_CLASSES: list = []


def register() -> None:
    _CLASSES[:] = schema_props.build_groups() + list(operators.CLASSES) + panels.build_panels()
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.binsynth = bpy.props.PointerProperty(type=_CLASSES[len(schema_props.SECTION_GROUPS)])


def unregister() -> None:
    for job in list(operators._JOBS.values()):
        job.cancel()
        job.close()
    operators._JOBS.clear()
    del bpy.types.Scene.binsynth
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
    _CLASSES.clear()
