"""The Blender side of the seam: the only package that imports ``bpy``.

``backend.render_scene`` takes a SceneRecipe and returns numpy arrays and plain data; nothing
after it touches Blender. Version-specific API calls live in ``compat``.
"""
