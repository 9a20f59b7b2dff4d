"""Grasps of a settled scene in the world frame: the class candidates moved onto each object,
scored against gravity, kept when reachable from above and when the gripper model is free of
the drawn meshes of the pile (the held object included), the bin and the table (python-fcl),
with the objects a rejected grasp hits named."""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import trimesh

from generator.grasps import models
from generator.grasps.candidates import ObjectGrasps
from generator.geometry.raster import cull_back_faces

UP = np.array([0.0, 0.0, 1.0])
TABLE_Z = 0.0  # the table's top is the world's z = 0 plane (blender/scene.py)
BIN, TABLE = "bin", "table"
INSIDE_RAY = np.array([0.36, 0.48, 0.8])  # a unit vector off the axes, so it seldom runs along an edge


@dataclass(frozen=True)
class PlacedObject:
    """One settled object as the grasp labels need it (world frame)."""

    instance_id: int
    T_world_from_object: np.ndarray
    mass_kg: float
    mesh: trimesh.Trimesh  # the drawn (rendered) mesh, object frame: what a robot's tool meets
    grasps: ObjectGrasps  # object frame
    bvh: fcl.BVHModel | None = None  # mesh_bvh(mesh), when the caller keeps one per mesh; else built here
    centre_of_mass: np.ndarray | None = None  # world frame; None: the object's origin (a rigid object's)


@dataclass
class WorldGrasps:
    """All candidates of a scene in the world frame, one row per grasp (per type)."""

    instance_id: np.ndarray  # (N,)
    position: np.ndarray  # (N, 3) suction contact, or the jaw's grasp centre
    rotation: np.ndarray  # (N, 3, 3) columns: approach, closing (jaw) / any tangent (suction), third
    width: np.ndarray  # (N,) jaw pad separation (width_m); 0 for suction
    contacts: np.ndarray  # (N, 2, 3) the jaw's two contacts; suction: the contact twice
    quality: np.ndarray  # (N,) suction: rim deviation (m); jaw: minimum friction coefficient
    score: np.ndarray  # (N,) in [0, 1]
    reachable: np.ndarray  # (N,) bool
    blocked_by: list  # per grasp: instance ids and/or "bin", "table" hit; None where not checked

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, :, 0]

    @property
    def kept(self) -> np.ndarray:
        return self.reachable & np.array([b == [] for b in self.blocked_by], bool)


@dataclass
class SceneGrasps:
    suction: WorldGrasps
    parallel_jaw: WorldGrasps


def _frame_from_approach(approaches: np.ndarray) -> np.ndarray:
    t1, t2 = models.tangent_basis(approaches)
    return np.stack([approaches, t1, t2], axis=-1)


def mesh_bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
    """The triangles as fcl's bounding-volume tree (a scanned mesh's takes a quarter second)."""
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64))
    bvh.endModel()
    return bvh


class Obstacles:
    """The scene's drawn geometry (each object's render mesh and the bin as triangle BVHs) with
    an AABB pre-filter in numpy (fcl then tests the few pairs left), so that every hit of a
    gripper is found, not only the first. The physics' convex pieces stand up to millimetres
    outside a bowl or a bottle and would reject grasps that are clear of the real shape."""

    def __init__(self, objects: list[PlacedObject], bin_mesh: trimesh.Trimesh):
        self.names: list = []
        self.geometry: list[fcl.CollisionObject] = []
        self.meshes: list[trimesh.Trimesh | None] = []  # object frame, for the inside test
        self.frames: list[tuple[np.ndarray, np.ndarray]] = []
        boxes = []
        for obj in objects:
            R, t = obj.T_world_from_object[:3, :3], obj.T_world_from_object[:3, 3]
            world = np.asarray(obj.mesh.vertices) @ R.T + t
            self.names.append(obj.instance_id)
            bvh = obj.bvh if obj.bvh is not None else mesh_bvh(obj.mesh)
            self.geometry.append(fcl.CollisionObject(bvh, fcl.Transform(R, t)))
            # an open sheet (a cloth) has no inside: like the bin's shell, a tool in it crosses a face
            self.meshes.append(None if not cull_back_faces(obj.mesh) and not obj.mesh.is_watertight else obj.mesh)
            self.frames.append((R, t))
            boxes.append([world.min(axis=0), world.max(axis=0)])
        self.names.append(BIN)
        self.geometry.append(fcl.CollisionObject(mesh_bvh(bin_mesh), fcl.Transform()))
        self.meshes.append(None)  # a thin shell: a tool cannot sit inside its material without crossing a face
        self.frames.append((np.eye(3), np.zeros(3)))
        boxes.append(np.asarray(bin_mesh.bounds, float))
        self.boxes = np.asarray(boxes)  # (P, 2, 3)
        self.table = fcl.CollisionObject(fcl.Halfspace(UP, TABLE_Z), fcl.Transform())

    def _inside(self, k: int, centre: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """A part that crosses no triangle of mesh k is wholly inside or wholly outside it (fcl
        tests a BVH's surface, not its volume): one point decides, and only a part whose box lies
        within the mesh's box can be inside. The point is inside a closed mesh when the first
        face a ray from it meets faces away from it (the ray leaves the material there)."""
        mesh = self.meshes[k]
        if mesh is None or not (np.all(self.boxes[k, 0] <= lo) and np.all(hi <= self.boxes[k, 1])):
            return False
        R, t = self.frames[k]
        _, faces = models.ray_first_hits(mesh.triangles, ((centre - t) @ R)[None], INSIDE_RAY[None])
        return bool(faces[0, 0] >= 0 and mesh.face_normals[faces[0, 0]] @ INSIDE_RAY > 0)

    def hits(self, parts: list[tuple]) -> list:
        """What the gripper touches, in a stable order (instance ids by increasing id, then "bin",
        "table"). A part is (fcl geometry, rotation, centre, half extents of a box around it in
        its own frame[, held]): one with ``held`` (an instance id) is tested against the other
        objects only (the seal ring's space, where the held surface is the seal test's business)."""
        found = set()
        for geometry, rotation, centre, half, *held in parts:
            gripper = fcl.CollisionObject(geometry, fcl.Transform(rotation, centre))
            reach = np.abs(rotation) @ half
            lo, hi = centre - reach, centre + reach
            overlap = np.all((self.boxes[:, 0] <= hi) & (self.boxes[:, 1] >= lo), axis=1)
            for k in np.flatnonzero(overlap):
                name = self.names[k]
                if held and (name == held[0] or not isinstance(name, int)):
                    continue
                if name not in found and (fcl.collide(self.geometry[k], gripper, fcl.CollisionRequest(),
                                                      fcl.CollisionResult()) or self._inside(k, centre, lo, hi)):
                    found.add(name)
            if not held and lo[2] <= TABLE_Z and TABLE not in found and fcl.collide(
                    self.table, gripper, fcl.CollisionRequest(), fcl.CollisionResult()):
                found.add(TABLE)
        return sorted(n for n in found if isinstance(n, int)) + [n for n in (BIN, TABLE) if n in found]


SEAL_GAP_M = 0.0005  # the seal ring's space starts this far off the contact


def suction_tool(cfg, contact: np.ndarray, rotation: np.ndarray, held: int | None = None) -> list:
    """The cup (a cylinder of the rim's radius, lifted off the surface by the seal tolerance plus
    a millimetre, so that only the seal ring below it meets the held object) and the shaft above
    it, along -approach. With ``held`` also the seal ring's space below the cup (from SEAL_GAP_M
    off the contact), which no other object may take: a sheet lying on the held object (a cloth
    on a box) covers the contact, and the cup would seal on the sheet instead."""
    up = -rotation[:, 0]
    # fcl cylinders lie along their local z: turn z onto the tool axis (a right-handed frame)
    frame = np.stack([rotation[:, 2], rotation[:, 1], up], axis=1)
    lift = cfg.suction_seal_tolerance_m + 0.001
    parts = []
    if held is not None:
        length = lift - SEAL_GAP_M
        parts.append((fcl.Cylinder(cfg.suction_radius_m, length), frame, contact + up * (SEAL_GAP_M + length / 2),
                      np.array([cfg.suction_radius_m, cfg.suction_radius_m, length / 2]), held))
    start = lift
    for radius, length in ((cfg.suction_radius_m, cfg.suction_cup_height_m),
                           (cfg.suction_shaft_radius_m, cfg.suction_shaft_length_m)):
        parts.append((fcl.Cylinder(radius, length), frame, contact + up * (start + length / 2),
                      np.array([radius, radius, length / 2])))
        start += length
    return parts


def jaw_tool(cfg, centre: np.ndarray, rotation: np.ndarray, width: float) -> list:
    """Two finger boxes centred on the gripper origin along the approach, opened to the pad
    separation plus the clearance on each side, and the palm behind them."""
    approach, closing = rotation[:, 0], rotation[:, 1]
    length, thick = cfg.jaw_finger_length_m, cfg.jaw_finger_thickness_m
    offset = width / 2 + cfg.jaw_clearance_m + thick / 2
    finger_centre = centre
    finger_size = np.array([length, thick, cfg.jaw_finger_width_m])
    palm_size = np.array([thick, width + 2 * cfg.jaw_clearance_m + 2 * thick, cfg.jaw_finger_width_m])
    return [(fcl.Box(*finger_size), rotation, finger_centre + closing * offset, finger_size / 2),
            (fcl.Box(*finger_size), rotation, finger_centre - closing * offset, finger_size / 2),
            (fcl.Box(*palm_size), rotation, centre - approach * (length + thick) / 2, palm_size / 2)]


def _reachable(approaches: np.ndarray, cone_deg: float) -> np.ndarray:
    # approach vectors point from the gripper into the object: from above means along -Z
    return approaches @ -UP >= np.cos(np.radians(cone_deg)) - 1e-12


def scene_grasps(objects: list[PlacedObject], bin_mesh: trimesh.Trimesh, cfg) -> SceneGrasps:
    """World-frame grasps of every object, scored, with reach and collisions checked."""
    obstacles = Obstacles(objects, bin_mesh)
    gravity = -UP * models.GRAVITY_M_S2
    suction, jaw = [], []
    for obj in objects:
        R, t = obj.T_world_from_object[:3, :3], obj.T_world_from_object[:3, 3]
        g = obj.grasps
        points = g.suction_points @ R.T + t
        approaches = -(g.suction_normals @ R.T)
        centre = t if obj.centre_of_mass is None else obj.centre_of_mass
        required = models.suction_required_force(points, approaches, centre, obj.mass_kg, cfg.suction_radius_m,
                                                 cfg.suction_friction, gravity)
        suction.append(dict(instance_id=np.full(len(points), obj.instance_id), position=points,
                            rotation=_frame_from_approach(approaches), width=np.zeros(len(points)),
                            contacts=np.repeat(points[:, None], 2, axis=1), quality=g.suction_deviation,
                            score=models.suction_score(required, cfg.suction_vacuum_force_n)))
        jaw.append(dict(instance_id=np.full(len(g.jaw_centres), obj.instance_id), position=g.jaw_centres @ R.T + t,
                        rotation=R @ g.jaw_rotations if len(g.jaw_centres) else np.zeros((0, 3, 3)),
                        width=g.jaw_widths, contacts=g.jaw_contacts @ R.T + t, quality=g.jaw_min_friction,
                        score=models.jaw_score(g.jaw_min_friction, cfg.jaw_friction)))

    def assemble(rows: list[dict], tool) -> WorldGrasps:
        merged = {k: np.concatenate([r[k] for r in rows]) if rows else np.zeros(0) for k in
                  ("instance_id", "position", "rotation", "width", "contacts", "quality", "score")}
        if not rows:
            merged.update(position=np.zeros((0, 3)), rotation=np.zeros((0, 3, 3)), contacts=np.zeros((0, 2, 3)))
        reachable = _reachable(merged["rotation"][:, :, 0], cfg.approach_cone_deg)
        blocked = []
        for k in range(len(reachable)):
            if not reachable[k]:
                blocked.append(None)
                continue
            blocked.append(obstacles.hits(tool(k, merged)))
        return WorldGrasps(merged["instance_id"].astype(int), merged["position"], merged["rotation"], merged["width"],
                           merged["contacts"], merged["quality"], merged["score"], reachable, blocked)

    # Neither tool may pass through the object it holds: a cup on a lying mug's inner wall would
    # send its shaft through the far wall.
    return SceneGrasps(
        assemble(suction, lambda k, m: suction_tool(cfg, m["position"][k], m["rotation"][k], int(m["instance_id"][k]))),
        assemble(jaw, lambda k, m: jaw_tool(cfg, m["position"][k], m["rotation"][k], float(m["width"][k]))))
