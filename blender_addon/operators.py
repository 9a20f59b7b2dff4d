"""Operators: thin calls into ``generator`` with the panel's settings, errors shown as reports.

The open scene is built from the same recipe (config + scene index) and by the same backend
functions as a headless run, so what the user sees is what a batch renders.
"""

from pathlib import Path

import bpy
import numpy as np
from bpy_extras.io_utils import ExportHelper, ImportHelper

from generator.errors import ConfigError
from generator.blender import authoring
from generator.blender.backend import ROLE_PROPERTY as ROLE
from generator.geometry.camera import intrinsics_from_config
from generator.config import load_config
from generator.library import resolve
from generator.recipe import sample_scene_recipe, sample_view
from generator.backend import SceneError
from generator.errors import OutputError

from . import schema_props
from .batch import BatchJob

USER_ERRORS = (ConfigError, SceneError, OutputError, OSError)


def settings(context):
    return context.scene.binsynth


def _reported(operator, error: Exception) -> set:
    operator.report({"ERROR"}, str(error).splitlines()[0] if str(error) else type(error).__name__)
    return {"CANCELLED"}


def _resolved(context):
    """(config, library) of the panel's settings: the same checks as a headless run of the saved config."""
    config = schema_props.to_config(settings(context))
    return config, resolve(config, "binsynth panel")


class BINSYNTH_OT_build_scene(bpy.types.Operator):
    """Build (or reset) the bin, table, lights and objects of the configured scene"""
    bl_idname = "binsynth.build_scene"
    bl_label = "Build bin scene"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            recipe, _ = authoring.build_open_scene(context.scene, *_resolved(context), settings(context).scene_index)
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"built scene {recipe.scene_id}: {len(recipe.objects)} objects")
        return {"FINISHED"}


class BINSYNTH_OT_drop_objects(bpy.types.Operator):
    """Drop the objects into the bin with the rigid-body solver, in the open scene"""
    bl_idname = "binsynth.drop_objects"
    bl_label = "Drop objects"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            physics = authoring.drop_open_scene(context.scene, *_resolved(context), settings(context).scene_index)
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"{len(physics.poses)} objects settled, {len(physics.removed)} fell out")
        return {"FINISHED"}


class BINSYNTH_OT_add_camera(bpy.types.Operator):
    """Add a camera view sampled from the configured ranges and make it the active camera"""
    bl_idname = "binsynth.add_camera"
    bl_label = "Add camera view"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from generator.blender import render

        try:
            config, library = _resolved(context)
        except USER_ERRORS as exc:
            return _reported(self, exc)
        scene = context.scene
        count = authoring.tagged_cameras(scene)
        recipe = sample_scene_recipe(config, library, settings(context).scene_index)
        rng = np.random.default_rng([config.dataset.seed, settings(context).scene_index, 1000 + count])
        view = sample_view(config, recipe.bin, rng, count)
        camera = render.create_camera(scene, view.intrinsics, config.camera, name=f"binsynth_view_{count:02d}")
        camera[ROLE] = "camera"
        render.place_camera(camera, view)
        self.report({"INFO"}, f"added {camera.name}")
        return {"FINISHED"}


class BINSYNTH_OT_render_view(bpy.types.Operator):
    """Render the active camera with every label into the output folder (a one-scene dataset)"""
    bl_idname = "binsynth.render_view"
    bl_label = "Render view with labels"

    def execute(self, context):
        from generator import pipeline
        from generator.blender import backend

        scene = context.scene
        try:
            if scene.camera is None:
                raise SceneError("no active camera: add a camera view first")
            config, library = _resolved(context)
            recipe = sample_scene_recipe(config, library, settings(context).scene_index)
            recipe = authoring.recipe_with_view(recipe, intrinsics_from_config(config.camera), scene.camera)
            out = Path(bpy.path.abspath(settings(context).output_dir))
            active = scene.camera
            try:
                summary = pipeline.generate_open_scene(config, library, recipe, scene, authoring.current_physics(scene),
                                                       out, backend=backend, overwrite=True)
            finally:
                scene.camera = active  # rendering goes through binsynth's own camera
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"wrote {summary.annotations} annotations to {out}")
        return {"FINISHED"}


class BINSYNTH_OT_preview_labels(bpy.types.Operator):
    """Draw the rendered view's labels over its image and show it in an Image Editor"""
    bl_idname = "binsynth.preview_labels"
    bl_label = "Preview labels"

    def execute(self, context):
        from generator.errors import DatasetError
        from generator.exports.preview import write_previews
        from generator.reader import DatasetReader

        out = Path(bpy.path.abspath(settings(context).output_dir))
        if not (out / "annotations.json").is_file():
            return _reported(self, SceneError(f"{out}: nothing rendered yet: render a view with labels first"))
        try:
            written = write_previews(DatasetReader(out), out / "previews", superquadrics=True)
        except (DatasetError, *USER_ERRORS) as exc:
            return _reported(self, exc)
        image = bpy.data.images.load(str(written[0]), check_existing=False)
        image.name = "binsynth preview"
        for area in (context.screen.areas if context.screen else []):
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = image
                break
        self.report({"INFO"}, f"preview: {written[0]}")
        return {"FINISHED"}


class BINSYNTH_OT_save_config(bpy.types.Operator, ExportHelper):
    """Save the panel's settings as a YAML config (the headless CLI reads it as it is)"""
    bl_idname = "binsynth.save_config"
    bl_label = "Save config"
    filename_ext = ".yaml"

    def execute(self, context):
        import yaml

        from generator.io import atomic

        try:
            config, _ = _resolved(context)  # a config that resolves here resolves headless too
            atomic.write_text(Path(self.filepath), yaml.safe_dump(config.to_dict(), sort_keys=False))
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"saved {self.filepath}")
        return {"FINISHED"}


class BINSYNTH_OT_load_config(bpy.types.Operator, ImportHelper):
    """Load a YAML config into the panel"""
    bl_idname = "binsynth.load_config"
    bl_label = "Load config"
    filename_ext = ".yaml"

    def execute(self, context):
        try:
            schema_props.load_into(settings(context), load_config(self.filepath))
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"loaded {self.filepath}")
        return {"FINISHED"}


TAG_ROLES = [("bin", "Bin", "the container objects are dropped into (passive collider)"),
             ("table", "Table", "what the bin stands on (passive collider)"),
             ("spawn_volume", "Spawn volume", "its bounding box is where objects are spawned and what counts as inside"),
             ("camera", "Camera", "a viewpoint of the camera rig (views cycle through the rig)"),
             ("light", "Light", "keep the scene's own lights and world instead of binsynth's"),
             ("none", "None", "remove the tag")]


class BINSYNTH_OT_tag_selected(bpy.types.Operator):
    """Tag the selected objects for use in a scene template"""
    bl_idname = "binsynth.tag_selected"
    bl_label = "Tag selected"
    bl_options = {"REGISTER", "UNDO"}

    role: bpy.props.EnumProperty(items=TAG_ROLES, name="role")

    def execute(self, context):
        selected = list(context.selected_objects)
        if not selected:
            return _reported(self, SceneError("select the objects to tag first"))
        for obj in selected:
            if self.role == "none":
                obj.pop(ROLE, None)
            else:
                obj[ROLE] = self.role
        self.report({"INFO"}, f"tagged {len(selected)} object(s) as {self.role}")
        return {"FINISHED"}


class BINSYNTH_OT_save_template(bpy.types.Operator, ExportHelper):
    """Save the open scene (without binsynth's generated objects) as a scene template and point the config at it"""
    bl_idname = "binsynth.save_template"
    bl_label = "Save scene template"
    filename_ext = ".blend"

    def execute(self, context):
        from generator.library.authored_scene import description_path
        from generator.io import atomic

        blend = Path(self.filepath)
        try:
            template = authoring.describe_open_scene(context.scene, blend)
            authoring.clear_built(context.scene)  # headless runs generate the pile themselves
            bpy.ops.wm.save_as_mainfile(filepath=str(blend), copy=True)
            atomic.write_json(description_path(blend), template.to_json())
            settings(context).bin.template_blend = str(blend)
        except USER_ERRORS as exc:
            return _reported(self, exc)
        self.report({"INFO"}, f"saved scene template {blend} (bin.template_blend is set)")
        return {"FINISHED"}


_JOBS: dict[str, BatchJob] = {}  # the running batch per window manager (one at a time)


class BINSYNTH_OT_batch_generate(bpy.types.Operator):
    """Generate the whole dataset in a background process; progress in the status bar, Esc cancels"""
    bl_idname = "binsynth.batch_generate"
    bl_label = "Generate dataset in background"

    wait: bpy.props.BoolProperty(default=False, options={"SKIP_SAVE"},
                                 description="block until done (scripts and tests without a UI event loop)")

    def execute(self, context):
        if "batch" in _JOBS:
            return _reported(self, SceneError("a batch is already running; cancel it first"))
        try:
            config, _ = _resolved(context)
            job = BatchJob(config.to_dict(), Path(bpy.path.abspath(settings(context).output_dir)))
        except USER_ERRORS as exc:
            return _reported(self, exc)
        _JOBS["batch"] = job
        if self.wait:
            job.process.wait()
            return self._finish(context, job)
        self._timer = context.window_manager.event_timer_add(0.5, window=context.window)
        context.window_manager.modal_handler_add(self)
        context.window_manager.progress_begin(0, job.scenes)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        job = _JOBS["batch"]
        if event.type == "ESC":
            job.cancel()
        if job.finished():
            return self._finish(context, job)
        if event.type == "TIMER":
            done = job.done_scenes()
            context.window_manager.progress_update(done)
            context.workspace.status_text_set(f"binsynth: {done}/{job.scenes} scenes in {job.out_dir} (Esc cancels)")
        return {"PASS_THROUGH"}

    def _finish(self, context, job):
        _JOBS.pop("batch", None)
        if getattr(self, "_timer", None):
            context.window_manager.event_timer_remove(self._timer)
            context.window_manager.progress_end()
            context.workspace.status_text_set(None)
        error = job.error()
        job.close()
        if job.cancelled:
            self.report({"WARNING"}, "batch cancelled; run it again to resume where it stopped")
            return {"CANCELLED"}
        if error:
            return _reported(self, SceneError(error))
        self.report({"INFO"}, f"batch done: {job.done_scenes()} scenes in {job.out_dir}")
        return {"FINISHED"}


class BINSYNTH_OT_batch_cancel(bpy.types.Operator):
    """Stop the running batch (finished scenes are kept; generating again resumes)"""
    bl_idname = "binsynth.batch_cancel"
    bl_label = "Cancel batch"

    @classmethod
    def poll(cls, context):
        return "batch" in _JOBS

    def execute(self, context):
        _JOBS["batch"].cancel()  # the modal operator sees the process end and reports
        return {"FINISHED"}


CLASSES = (BINSYNTH_OT_build_scene, BINSYNTH_OT_drop_objects, BINSYNTH_OT_add_camera, BINSYNTH_OT_render_view,
           BINSYNTH_OT_preview_labels, BINSYNTH_OT_save_config, BINSYNTH_OT_load_config, BINSYNTH_OT_tag_selected,
           BINSYNTH_OT_save_template, BINSYNTH_OT_batch_generate, BINSYNTH_OT_batch_cancel)
