"""Models of real sensors beside the ground truth (pure numpy, never imports bpy).

``DEPTH_SENSORS`` is the one table of ``sensor.depth.model``: a new model is a file of its own (its
config section and its measure function, see ``measurement``) plus an entry here. The config, the
pipeline, the Blender backend, the image records and the file names read the entry.
"""

from __future__ import annotations

from generator.sensors import stereo, structured_light
from generator.sensors.measurement import DepthSensor, simulated_depth_note

# In this order the models' sections follow range_m in sensor.depth (saved configs, config-docs).
DEPTH_SENSORS = {
    "none": DepthSensor("ground truth only", None, None, "ground truth: the renderer's planar z"),
    "structured_light": DepthSensor(
        "a projector beside the camera: shadow holes, Kinect-style noise, quantised disparity",
        structured_light.StructuredLightConfig, structured_light.measure, simulated_depth_note("structured_light")),
    "stereo": DepthSensor(
        "an IR stereo pair with a dot projector, matched by OpenCV's semi-global matching",
        stereo.StereoConfig, stereo.measure, simulated_depth_note("stereo"), needs_infrared=True,
        check_camera=stereo.check_camera),
}
