"""binsynth: synthetic bin-picking datasets from Blender.

Importing this package never imports ``bpy``; only ``generator.blender`` does.
"""

__version__ = "0.1.0"
