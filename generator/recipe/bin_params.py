"""The bin of a scene: the configured container (plain, a VDA KLT, or an authored scene's own) and
where its floor, rim and inside are."""

from __future__ import annotations

from dataclasses import dataclass, field

from generator.config import Config
from generator.geometry import bins
from generator.library import Library
from generator.library.authored_scene import AuthoredScene
from generator.recipe.finishes import MaterialParams


@dataclass(frozen=True)
class BinParams:
    outer_length_m: float
    outer_width_m: float
    height_m: float
    wall_thickness_m: float
    floor_thickness_m: float
    draft_angle_deg: float
    corner_radius_m: float
    color: tuple[float, float, float]
    roughness: float
    template_blend: str | None = None  # an authored scene (generator.library.authored_scene) replaces the procedural bin
    klt: str | None = None  # a VDA KLT (generator.geometry.bins.klt_mesh) of the size above, in place of the plain container
    # the scene's bin and table surfaces, drawn with the finishes (finishes.sample_surfaces)
    surface: MaterialParams | None = None
    table_surface: MaterialParams | None = None
    # that scene's description, from the library (not part of the recipe's record: the path is)
    authored_scene: AuthoredScene | None = field(default=None, compare=False, repr=False)

    def mesh(self):
        if self.template_blend:
            return self.authored_scene.bin_mesh()
        build = bins.klt_mesh if self.klt else bins.bin_mesh
        return build(self.outer_length_m, self.outer_width_m, self.height_m, self.wall_thickness_m,
                     self.floor_thickness_m, self.draft_angle_deg, self.corner_radius_m)

    def _wall_footprint(self) -> tuple[float, float]:
        """Outer length and width of the wall's top edge (inside a KLT's stacking rim)."""
        if self.klt:
            return bins.klt_shell_footprint(self.outer_length_m, self.outer_width_m, self.corner_radius_m)[:2]
        return self.outer_length_m, self.outer_width_m

    def centre_xy(self) -> tuple[float, float]:
        return self.authored_scene.centre_xy() if self.template_blend else (0.0, 0.0)

    def rim_z(self) -> float:
        return self.authored_scene.rim_z() if self.template_blend else self.height_m

    def floor_z(self) -> float:
        """Height of the inner floor's top."""
        return self.authored_scene.floor_z() if self.template_blend else self.floor_thickness_m

    def inner_rim_half_extents(self) -> tuple[float, float]:
        """Half extents (x, y) of the opening at the rim, around centre_xy: what counts as inside the bin
        (an authored bin's whole footprint: its own shape decides, ``AuthoredScene.holds``)."""
        if self.template_blend:
            return self.authored_scene.footprint_half_extents()
        length, width = self._wall_footprint()
        return length / 2 - self.wall_thickness_m, width / 2 - self.wall_thickness_m

    def inner_volume(self) -> float:
        """Volume of the cavity up to the rim (m^3): the bin's convex hull less its material."""
        mesh = self.mesh()
        return float(mesh.convex_hull.volume - mesh.volume)

    def inner_floor_half_extents(self) -> tuple[float, float]:
        """Half extents (x, y) of the floor (around centre_xy) that objects are spawned over."""
        if self.template_blend:
            return self.authored_scene.spawn_half_extents()
        return bins.bin_inner_floor_half_extents(*self._wall_footprint(), self.height_m,
                                                   self.wall_thickness_m, self.floor_thickness_m, self.draft_angle_deg)


def configured_bin(config: Config, library: Library) -> BinParams:
    """The config's bin, before its surfaces are drawn."""
    return BinParams(**config.bin.model_dump(), authored_scene=library.authored_scene)
