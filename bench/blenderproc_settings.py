"""BlenderProc 2.8.0's render settings, read from its source (the PyPI wheel ``blenderproc==2.8.0``).

``DEFAULT`` is what ``bproc.init()`` leaves in ``scene.cycles`` (its DefaultConfig); ``RECIPE`` is the
64-spp bin recipe of bench/bench_blenderproc.py: DEFAULT with ``set_max_amount_of_samples(64)`` and
``set_noise_threshold(0)``. Keys are ``scene.cycles`` property names, values as Cycles reads them back.
bench_blenderproc.py checks both tables against the values BlenderProc itself sets on bpy 4.2.0.

Sources are files of the wheel; ``init()`` (python/utility/Initializer.py:16) calls
``_Initializer.set_default_parameters`` (Initializer.py:103-142), which applies DefaultConfig
(python/utility/DefaultConfig.py) through python/renderer/RendererUtility.py. Entries marked
"Blender 4.2 default" are ones BlenderProc never sets: they are listed because later Blenders may
change their defaults, and a scene rendered "with BlenderProc's settings" must not inherit ours.

Not in ``scene.cycles``, so kept apart:
- BlenderProc's default denoiser "INTEL" (DefaultConfig.py:33) is not Cycles' denoiser: ``set_denoiser``
  (RendererUtility.py:26) turns Cycles' off (``disable_all_denoiser``, RendererUtility.py:797-798) and
  inserts a compositor OpenImageDenoise node fed by the diffuse-colour and normal passes
  (RendererUtility.py:42-65): ``COMPOSITOR_DENOISE``. Hence ``use_denoising`` is False in both tables.
  ``DENOISE_IN_CYCLES`` is our nearest Cycles-side equivalent (Blender 5's compositor has no
  ``scene.node_tree``); it is our reading, not BlenderProc's code: Cycles' denoising albedo also covers
  glossy and transmission colour, the diffuse-colour pass does not.
- ``scene.render`` settings: ``RENDER``; the view transform and world: ``VIEW_TRANSFORM``, ``WORLD_BACKGROUND``.
- The device: ``set_render_devices()`` (RendererUtility.py:846-918, called by Initializer.py:42) takes
  OptiX, then CUDA, then HIP when Cycles lists one, else the CPU; it depends on the machine.
"""

from __future__ import annotations

DEFAULT = {
    # DefaultConfig.samples = 1024 (DefaultConfig.py:30) -> set_max_amount_of_samples (RendererUtility.py:176),
    # called by Initializer.py:118
    "samples": 1024,
    # DefaultConfig.sampling_noise_threshold = 0.01 (DefaultConfig.py:31) -> set_noise_threshold
    # (RendererUtility.py:163-164), called by Initializer.py:119
    "use_adaptive_sampling": True,
    "adaptive_threshold": 0.01,
    "adaptive_min_samples": 0,  # Blender 4.2 default
    # set_denoiser("INTEL") (Initializer.py:124) -> disable_all_denoiser (RendererUtility.py:798); the
    # denoising itself is the compositor node of COMPOSITOR_DENOISE
    "use_denoising": False,
    # toggle_light_tree(False) (RendererUtility.py:135), called by Initializer.py:126
    "use_light_tree": False,
    # set_light_bounces (RendererUtility.py:70-100), called by Initializer.py:130-136 with DefaultConfig.py:35-41
    "diffuse_bounces": 3,  # DefaultConfig.py:35, RendererUtility.py:88
    "glossy_bounces": 0,  # DefaultConfig.py:36, RendererUtility.py:90
    "ao_bounces_render": 3,  # DefaultConfig.py:37, RendererUtility.py:92 (used only with fast GI, which is off)
    "max_bounces": 3,  # DefaultConfig.py:38, RendererUtility.py:94
    "transmission_bounces": 0,  # DefaultConfig.py:39, RendererUtility.py:96
    "transparent_max_bounces": 8,  # DefaultConfig.py:40, RendererUtility.py:98
    "volume_bounces": 0,  # DefaultConfig.py:41, RendererUtility.py:100
    # render_init (RendererUtility.py:776-788), called by Initializer.py:116
    "debug_bvh_type": "STATIC_BVH",  # RendererUtility.py:785
    "debug_use_spatial_splits": True,  # RendererUtility.py:786
    # Blender 4.2 defaults that BlenderProc leaves alone
    "caustics_reflective": True,
    "caustics_refractive": True,
    "blur_glossy": 1.0,  # filter glossy
    "sample_clamp_direct": 0.0,  # no clamping of direct light
    "sample_clamp_indirect": 10.0,
    "light_sampling_threshold": 0.01,
    "min_light_bounces": 0,
    "min_transparent_bounces": 0,
    "use_fast_gi": False,
    "tile_size": 2048,
    "use_auto_tile": True,
    "pixel_filter_type": "BLACKMAN_HARRIS",
    "filter_width": 1.5,
    "seed": 0,
    "use_animated_seed": False,
}

# The recipe's two calls, bproc.renderer.set_max_amount_of_samples(64) (RendererUtility.py:176) and
# bproc.renderer.set_noise_threshold(0) (RendererUtility.py:166: a threshold of 0 turns adaptive sampling off)
RECIPE = {**DEFAULT, "samples": 64, "use_adaptive_sampling": False}

RENDER = {
    "use_persistent_data": True,  # render_init, RendererUtility.py:788
    "threads_mode": "AUTO",  # set_cpu_threads(0) (Initializer.py:123) -> RendererUtility.py:114
    # DefaultConfig.simplify_subdivision_render = 3 (DefaultConfig.py:34) -> set_simplify_subdivision_render
    # (RendererUtility.py:144-145), called by Initializer.py:128
    "use_simplify": True,
    "simplify_subdivision_render": 3,
    "resolution_percentage": 100,  # render_init, RendererUtility.py:781
    # DefaultConfig.enable_transparency = False (DefaultConfig.py:28) -> set_output_format (RendererUtility.py:749),
    # called by Initializer.py:138-142
    "film_transparent": False,
}

# DefaultConfig.view_transform (DefaultConfig.py:44) -> set_output_format (RendererUtility.py:758)
VIEW_TRANSFORM = "Filmic"
# DefaultConfig.world_background (DefaultConfig.py:43) -> set_world_background (RendererUtility.py:822), strength 1
WORLD_BACKGROUND = (0.05, 0.05, 0.05)

# set_denoiser("INTEL"), RendererUtility.py:42-65: a CompositorNodeDenoise between the render layer's Image
# and the composite output, its Albedo from the DiffCol pass and its Normal from the Normal pass (both passes
# turned on at RendererUtility.py:49-50). prefilter and use_hdr are the node's Blender 4.2 defaults.
COMPOSITOR_DENOISE = {
    "node": "CompositorNodeDenoise",
    "albedo_pass": "DiffCol",
    "normal_pass": "Normal",
    "prefilter": "ACCURATE",
    "use_hdr": True,
}

# Our nearest equivalent of COMPOSITOR_DENOISE inside Cycles (see the module's docstring).
DENOISE_IN_CYCLES = {
    "use_denoising": True,
    "denoiser": "OPENIMAGEDENOISE",
    "denoising_input_passes": "RGB_ALBEDO_NORMAL",
    "denoising_prefilter": "ACCURATE",
}


def mismatches(table: dict, settings) -> dict:
    """The entries of ``table`` whose value ``settings`` (e.g. ``scene.cycles``) does not hold: name -> [table, read].

    Floats are compared at single precision, as Blender stores them."""
    out = {}
    for name, want in table.items():
        got = getattr(settings, name)
        same = abs(got - want) <= 1e-6 * max(1.0, abs(want)) if isinstance(want, float) else got == want
        if not same:
            out[name] = [want, got]
    return out
