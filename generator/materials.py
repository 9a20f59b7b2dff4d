"""Material families and material roles, named once.

A family is what a surface is made of: object templates name one (``material.family``), the recipe
draws each instance's finish from its ranges, and the depth sensors ask whether they see through it
or it mirrors their light. A role is what a material is for in a built scene (the bin, the table, an
object, a distractor): the Blender scene names its materials by role.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Family:
    # Principled BSDF inputs (as MaterialParams fields) and the range each instance draws from, in
    # this order; colour, roughness and metallic come from the template.
    finish: dict[str, tuple[float, float]]
    see_through: bool = False  # transparent: a depth sensor measures what lies behind it
    mirrors: bool = False  # bare metal: it mirrors a depth sensor's light (and is fully metallic)
    # a sheet (film): its light passes each face straight through, unbent (the Blender material
    # is a thin wall, not a solid of that IOR), and reflects by the Fresnel law of its IOR
    thin: bool = False


# Finishes in physical terms (IOR of the material, gloss of its coating). Moulded PP/ABS ~1.46-1.5,
# PET 1.57, soda-lime glass 1.52; fruit skin scatters light a few millimetres under a waxy coat;
# tinplate is bare metal; packaging film is LDPE (1.51) or PET (1.57), printed film has a lacquer
# over its ink, paper a faint sheen, fabric a strong one (fibres). The order is the templates' list of families.
FAMILIES = {
    "plastic": Family({"ior": (1.46, 1.52), "specular": (0.45, 0.55)}),
    "cardboard": Family({"ior": (1.45, 1.55), "specular": (0.25, 0.45), "coat": (0.0, 0.25), "sheen": (0.0, 0.15)}),
    "metal": Family({"ior": (1.5, 1.5), "specular": (0.5, 0.5), "coat": (0.0, 0.3)}, mirrors=True),
    "brushed_metal": Family({"ior": (1.5, 1.5), "specular": (0.5, 0.5), "anisotropic": (0.5, 0.9),
                             "anisotropic_rotation": (0.0, 1.0)}, mirrors=True),
    "rubber": Family({"ior": (1.5, 1.53), "specular": (0.2, 0.35), "sheen": (0.1, 0.3)}),
    "fruit": Family({"ior": (1.38, 1.45), "specular": (0.4, 0.6), "coat": (0.05, 0.3), "subsurface": (0.1, 0.3),
                     "subsurface_scale_m": (0.002, 0.006)}),
    "wood": Family({"ior": (1.5, 1.55), "specular": (0.3, 0.45), "coat": (0.0, 0.2)}),
    "clear_plastic": Family({"ior": (1.49, 1.58), "specular": (0.5, 0.5), "transmission": (0.95, 1.0)},
                            see_through=True),
    "glass": Family({"ior": (1.5, 1.52), "specular": (0.5, 0.5), "transmission": (1.0, 1.0)}, see_through=True),
    "film_clear": Family({"ior": (1.5, 1.57), "specular": (0.5, 0.5), "transmission": (0.85, 0.97)},
                         see_through=True, thin=True),
    "film_printed": Family({"ior": (1.5, 1.57), "specular": (0.5, 0.6), "coat": (0.4, 0.9)}),
    "paper": Family({"ior": (1.45, 1.5), "specular": (0.2, 0.35), "sheen": (0.0, 0.1)}),
    "fabric": Family({"ior": (1.45, 1.5), "specular": (0.1, 0.25), "sheen": (0.5, 1.0)}),
}
SEE_THROUGH = tuple(name for name, family in FAMILIES.items() if family.see_through)
MIRRORING = tuple(name for name, family in FAMILIES.items() if family.mirrors)

# Roles: the Blender material of each part of a scene, by name.
BIN_MATERIAL = "bin_polypropylene"
TABLE_MATERIAL = "table"


def object_material(instance_id: int) -> str:
    return f"mat_{instance_id:03d}"


def distractor_material(index: int) -> str:
    return f"distractor_{index:02d}"
