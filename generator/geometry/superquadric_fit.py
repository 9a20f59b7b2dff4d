"""Robust superquadric fitting in the EMS style (pure numpy/scipy), and part fits for whole meshes.

One part: the points' radial distances to the superquadric follow a mixture of an isotropic 3D
Gaussian (inliers; 3D so that it is a density per cubic metre like the uniform outlier term over
the points' bounding box) and a uniform outlier density. The E-step gives each point its inlier
probability; the M-step is a bounded least-squares fit (scipy) of the weighted radial distances,
then sigma and the outlier share are re-estimated. Local minima are escaped by re-running from
similarity candidates (docs/labels.md, "Superquadrics"): the dual shape, and the z axis swapped with x or y (axis
mismatch); the candidate with the highest likelihood wins.

A mesh: its convex decomposition (coacd, ``generator.geometry.meshes``) splits it into parts; points
sampled on the original surface go to their nearest part; parts below a volume share are dropped
and the smallest are merged until at most ``max_parts`` remain; each part is fitted.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np
import trimesh
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from generator.geometry import meshes
from generator.geometry.superquadrics import EPS_RANGE, Superquadric, canonical, duality_scale_factor, fit_quality

FIT_VERSION = 2  # part of the cache key: bump when the fitting changes its results


@dataclass(frozen=True)
class FitSettings:
    max_parts: int = 6
    min_volume_share: float = 0.03
    merge_gain: float = 0.08  # merge two parts when their joint hull adds less than this share of volume
    merge_gains: tuple[float, ...] = (0.08, 0.02)  # fit_mesh tries each
    more_parts_gain: float = 0.1
    cut_face_depth_m: float = 0.0015  # hull samples this deep inside the mesh lie on a cut between parts
    points: int = 6000  # sampled on the mesh surface for the whole object
    max_points_per_part: int = 5000
    em_iterations: int = 8
    coarse_points: int = 500
    refine_iterations: int = 4
    refine_candidates: int = 2
    switch_from: int = 2
    switch_rounds: int = 2


@dataclass(frozen=True)
class PartFit:
    sq: Superquadric
    inlier_share: float
    sigma_m: float
    log_likelihood: float


@dataclass(frozen=True)
class MeshFit:
    parts: list[Superquadric]  # canonical, object frame
    quality: dict  # chamfer_l1_m, hausdorff95_m


def _rodrigues(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (scipy's Rotation costs more than the residual itself)."""
    angle = math.sqrt(float(v @ v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * cross + (1 - math.cos(angle)) * (cross @ cross)


def _params_to_sq(x: np.ndarray, R0: np.ndarray) -> Superquadric:
    R = R0 @ _rodrigues(x[5:8])
    return Superquadric(float(x[0]), float(x[1]), (float(x[2]), float(x[3]), float(x[4])), R, x[8:11].copy())


def _radial(x: np.ndarray, R0: np.ndarray, points: np.ndarray, jacobian: bool = False):
    """Radial distance (the EMS residual) of each point; with ``jacobian`` also d(distance)/dx.

    x = (eps1, eps2, a_x, a_y, a_z, rotation vector (3), centre (3)); the frame is R0 @ rot(x).
    The Jacobian is analytic (a finite-difference one costs 12 evaluations); for the rotation it
    is the derivative at a small rotation vector, which is what the EM loop keeps it (it re-bases
    R0 after every fit).
    """
    e1, e2 = x[0], x[1]
    frame = R0 @ _rodrigues(x[5:8])
    local = (points - x[8:11]) @ frame
    scaled = np.maximum(np.abs(local) / x[2:5], 1e-9)
    log_s = np.log(scaled)
    px, py = np.exp((2 / e2) * log_s[:, 0]), np.exp((2 / e2) * log_s[:, 1])  # |q/a|^(2/eps)
    pz = np.exp((2 / e1) * log_s[:, 2])
    A = px + py
    log_A = np.log(A)
    xy = np.exp((e2 / e1) * log_A)
    F = np.minimum(xy + pz, 1e12)
    log_F = np.log(F)
    shrink = np.exp(-(e1 / 2) * log_F)  # F^(-eps1/2)
    r = np.sqrt(np.einsum("ij,ij->i", local, local))
    d = r * (1.0 - shrink)
    if not jacobian:
        return d
    dd_dF = r * (e1 / 2) * shrink / F
    xy_over_A = xy / A
    dF_de1 = -(e2 / e1 ** 2) * xy * log_A - (2 / e1 ** 2) * pz * log_s[:, 2]
    dA_de2 = -(2 / e2 ** 2) * (px * log_s[:, 0] + py * log_s[:, 1])
    dF_de2 = xy * (log_A / e1 + (e2 / e1) * dA_de2 / A)
    dF_da = np.column_stack([-(2 / e1) * xy_over_A * px / x[2], -(2 / e1) * xy_over_A * py / x[3], -(2 / e1) * pz / x[4]])
    safe = np.where(np.abs(local) < 1e-12, 1e-12, local)
    dF_dq = np.column_stack([(2 / e1) * xy_over_A * px / safe[:, 0], (2 / e1) * xy_over_A * py / safe[:, 1],
                             (2 / e1) * pz / safe[:, 2]])
    dd_dq = local / np.maximum(r, 1e-12)[:, None] * (1.0 - shrink)[:, None] + dd_dF[:, None] * dF_dq
    J = np.empty((len(points), 11))
    J[:, 0] = r * 0.5 * shrink * log_F + dd_dF * dF_de1
    J[:, 1] = dd_dF * dF_de2
    J[:, 2:5] = dd_dF[:, None] * dF_da
    J[:, 5:8] = np.cross(dd_dq, local)  # q(v) ~ q + q x v for a small rotation v of the frame
    J[:, 8:11] = -dd_dq @ frame.T
    return d, J


def _bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exponents in EPS_RANGE; the shape no larger than the points' extent and centred among
    them (otherwise a huge superquadric can pass a flat patch through its face)."""
    low, high = points.min(axis=0), points.max(axis=0)
    half = 0.6 * float(np.linalg.norm(high - low))
    lo = np.r_[EPS_RANGE[0], EPS_RANGE[0], [1e-4] * 3, [-2 * math.pi] * 3, low]
    hi = np.r_[EPS_RANGE[1], EPS_RANGE[1], [half] * 3, [2 * math.pi] * 3, high]
    return lo, hi


def _clip_into(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    margin = 1e-6 * np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    return np.clip(x, lo + margin, hi - margin)


def _ems(points: np.ndarray, start: Superquadric, outlier_density: float, iterations: int) -> tuple[np.ndarray, np.ndarray, float]:
    """EM from ``start``: returns (parameters, frame R0, log-likelihood)."""
    R0 = np.asarray(start.R, float)
    x = np.r_[start.eps1, start.eps2, start.scale, np.zeros(3), start.t]
    size = float(np.ptp(points, axis=0).max())
    lo, hi = _bounds(points)
    x = _clip_into(x, lo, hi)
    sigma2 = (0.05 * size) ** 2
    w_out = 0.3
    log_likelihood = -np.inf
    for _ in range(iterations):
        d = _radial(x, R0, points)
        gauss = np.exp(-d ** 2 / (2 * sigma2)) / (2 * math.pi * sigma2) ** 1.5
        inlier = (1 - w_out) * gauss
        z = inlier / (inlier + w_out * outlier_density + 1e-300)
        weights = np.sqrt(z)
        result = least_squares(lambda v: weights * _radial(v, R0, points), x, bounds=(lo, hi), method="trf",
                               jac=lambda v: weights[:, None] * _radial(v, R0, points, jacobian=True)[1],
                               x_scale="jac", max_nfev=40, ftol=1e-6, xtol=1e-6)
        x = result.x.copy()
        R0 = R0 @ _rodrigues(x[5:8])  # re-base, so the rotation's Jacobian stays exact
        x[5:8] = 0.0
        d = _radial(x, R0, points)
        sigma2 = max(float(np.sum(z * d ** 2) / (3 * max(z.sum(), 1e-9))), (1e-5 * size) ** 2)
        w_out = float(np.clip(1 - z.mean(), 0.01, 0.9))
        gauss = np.exp(-d ** 2 / (2 * sigma2)) / (2 * math.pi * sigma2) ** 1.5
        new_ll = float(np.sum(np.log((1 - w_out) * gauss + w_out * outlier_density + 1e-300)))
        if abs(new_ll - log_likelihood) < 1e-4 * abs(new_ll):
            log_likelihood = new_ll
            break
        log_likelihood = new_ll
    return x, R0, log_likelihood


def _pca_starts(points: np.ndarray) -> list[Superquadric]:
    """Ellipsoids on the points' principal axes, each axis once as z, with robust centre and scales."""
    centre = np.median(points, axis=0)
    _, vectors = np.linalg.eigh(np.cov((points - centre).T))
    starts = []
    for z_axis in range(3):
        order = [(z_axis + 1) % 3, (z_axis + 2) % 3, z_axis]
        R = vectors[:, order]
        if np.linalg.det(R) < 0:
            R[:, 0] *= -1
        # two similar extents leave the principal axes anywhere in their plane: also try 45 degrees off
        for turn in (0.0, math.pi / 4):
            frame = R @ _rodrigues(np.array([0.0, 0.0, turn]))
            local = (points - centre) @ frame
            scale = tuple(float(max(np.percentile(np.abs(local[:, k]), 95), 1e-4)) for k in range(3))
            starts.append(Superquadric(1.0, 1.0, scale, frame, centre))
    return starts


def _switch_candidates(sq: Superquadric) -> list[Superquadric]:
    """Similar shapes the optimiser cannot walk to: the dual, and z swapped with x or with y."""
    a = np.asarray(sq.scale)
    R = np.asarray(sq.R)
    mean_xy = (a[0] + a[1]) / 2 * duality_scale_factor(sq.eps2)
    turn = Rotation.from_euler("z", math.pi / 4).as_matrix()
    candidates = [Superquadric(sq.eps1, 2 - sq.eps2, (mean_xy, mean_xy, a[2]), R @ turn, sq.t)]
    for axis in (0, 1):  # a cyclic relabelling keeps the frame right-handed
        order = [(axis + 1) % 3, (axis + 2) % 3, axis]
        eps = (sq.eps1 + sq.eps2) / 2
        candidates.append(Superquadric(eps, eps, tuple(a[order]), R[:, order], sq.t))
    return candidates


def fit_superquadric(points: np.ndarray, settings: FitSettings = FitSettings()) -> PartFit:
    """One superquadric for a point set that may hold noise and outliers."""
    points = np.asarray(points, float)
    extent = np.ptp(points, axis=0)
    outlier_density = 1.0 / float(np.prod(np.maximum(extent, 1e-3 * extent.max())))
    # Starts and switch candidates are compared on a subsample; only the winner sees every point.
    coarse = points
    if len(points) > settings.coarse_points:
        coarse = points[np.random.default_rng(0).choice(len(points), settings.coarse_points, replace=False)]

    def run(start: Superquadric, on: np.ndarray = coarse, iterations: int = settings.em_iterations):
        x, R, ll = _ems(on, start, outlier_density, iterations)
        return _params_to_sq(x, R), ll

    results = [run(s) for s in _pca_starts(points)]
    # switch from the leading minima, not only the best: a subsample can rank close minima wrongly
    frontier = sorted(results, key=lambda r: -r[1])[:settings.switch_from]
    for _ in range(settings.switch_rounds):
        best_ll = max(ll for _, ll in results)
        switched = [run(candidate) for sq, _ in frontier for candidate in _switch_candidates(sq)]
        results += switched
        frontier = [r for r in sorted(switched, key=lambda r: -r[1])[:settings.switch_from]
                    if r[1] > best_ll + 1e-6 * abs(best_ll)]
        if not frontier:
            break
    if coarse is points:
        best_sq, best_ll = max(results, key=lambda r: r[1])
    else:  # a subsample can rank two close minima wrongly: refine the leaders on every point
        leaders = sorted(results, key=lambda r: -r[1])[:settings.refine_candidates]
        best_sq, best_ll = max((run(sq, points, settings.refine_iterations) for sq, _ in leaders), key=lambda r: r[1])
    d = best_sq.radial_distance(points)
    sigma = float(np.sqrt(np.median(d ** 2)))
    return PartFit(best_sq, float(np.mean(np.abs(d) < 3 * max(sigma, 1e-4))), sigma, best_ll)


def _assign_to_parts(points: np.ndarray, hulls: list[trimesh.Trimesh]) -> np.ndarray:
    """Index of the convex part each surface point is nearest to (distance 0 inside a part)."""
    distances = [np.maximum(-trimesh.proximity.signed_distance(hull, points), 0.0) for hull in hulls]
    return np.argmin(np.asarray(distances), axis=0)


def merge_parts(parts: list[np.ndarray], settings: FitSettings) -> list[trimesh.Trimesh]:
    """Convex parts that each add something: parts under ``min_volume_share`` dropped, then the
    pair whose joint hull adds least volume merged while it adds under ``merge_gain`` (or while
    more than ``max_parts`` remain)."""
    hulls = [trimesh.convex.convex_hull(p) for p in parts]
    total = sum(h.volume for h in hulls)
    hulls = [h for h in hulls if h.volume >= settings.min_volume_share * total] or [max(hulls, key=lambda h: h.volume)]
    while len(hulls) > 1:
        best = None
        for i in range(len(hulls)):
            for j in range(i + 1, len(hulls)):
                joint = trimesh.convex.convex_hull(np.vstack([hulls[i].vertices, hulls[j].vertices]))
                gain = joint.volume / (hulls[i].volume + hulls[j].volume) - 1
                if best is None or gain < best[0]:
                    best = (gain, i, j, joint)
        gain, i, j, joint = best
        if gain >= settings.merge_gain and len(hulls) <= settings.max_parts:
            break
        hulls = [h for k, h in enumerate(hulls) if k not in (i, j)] + [joint]
    return hulls


def split_into_parts(mesh: trimesh.Trimesh, parts: list[np.ndarray], settings: FitSettings,
                     seed: int = 0) -> list[np.ndarray]:
    """One closed point set per kept part: the points sampled on the original surface that are
    nearest to it, plus samples of its cut faces (hull faces inside the mesh), so that every
    part's surface is complete and its fit well posed."""
    points, _ = trimesh.sample.sample_surface(mesh, settings.points, seed=seed)
    if len(parts) <= 1:
        return [points]
    hulls = merge_parts(parts, settings)
    if len(hulls) == 1:
        return [points]
    label = _assign_to_parts(points, hulls)
    density = settings.points / mesh.area
    result = []
    for k, hull in enumerate(hulls):
        samples, _ = trimesh.sample.sample_surface(hull, max(int(density * hull.area), 50), seed=seed + k)
        cut = samples[trimesh.proximity.signed_distance(mesh, samples) > settings.cut_face_depth_m]
        own = points[label == k]
        if len(own) >= 20:
            result.append(np.vstack([own, cut]))
    return result


def _fit_split(mesh: trimesh.Trimesh, parts: list[np.ndarray], settings: FitSettings) -> MeshFit:
    rng = np.random.default_rng(0)
    fitted = []
    for part_points in split_into_parts(mesh, parts, settings):
        if len(part_points) > settings.max_points_per_part:
            part_points = part_points[rng.choice(len(part_points), settings.max_points_per_part, replace=False)]
        fitted.append(canonical(fit_superquadric(part_points, settings).sq))
    fitted.sort(key=lambda sq: -sq.volume())
    return MeshFit(fitted, fit_quality(mesh, fitted))


def fit_mesh(mesh: trimesh.Trimesh, parts: list[np.ndarray], settings: FitSettings = FitSettings()) -> MeshFit:
    """Canonical superquadric parts (sorted by volume, largest first) of a mesh and their fit quality.

    Whether a part adds enough to be kept is decided by the result: the object is fitted as one
    part and with the parts merged at each of ``merge_gains``; more parts win only when they cut
    the Chamfer distance by ``more_parts_gain``.
    """
    best = _fit_split(mesh, [], settings)
    for gain in settings.merge_gains:
        candidate = _fit_split(mesh, parts, replace(settings, merge_gain=gain))
        if len(candidate.parts) > len(best.parts) and \
                candidate.quality["chamfer_l1_m"] < (1 - settings.more_parts_gain) * best.quality["chamfer_l1_m"]:
            best = candidate
    return best


def _record(fit: MeshFit) -> dict:
    return {"parts": [p.to_record() for p in fit.parts], "quality": fit.quality}


def _from_record(data: dict) -> MeshFit:
    parts = [Superquadric(p["eps1"], p["eps2"], tuple(p["scale"]), np.asarray(p["R"]), np.asarray(p["t"])) for p in data["parts"]]
    return MeshFit(parts, data["quality"])


def cache_key(digest: str, settings: FitSettings) -> str:
    return hashlib.sha256(f"{digest}|{settings}|fit v{FIT_VERSION}".encode()).hexdigest()[:20]


def cached_mesh_fit(mesh: trimesh.Trimesh, settings: FitSettings = FitSettings(), cache_dir=None) -> MeshFit:
    """``fit_mesh`` of a watertight mesh in its own frame, cached by its content (generator.geometry.meshes)."""
    key = cache_key(meshes.mesh_digest(mesh), settings)
    found = meshes.cached_json("sqfit", key)
    if found is None:
        found = _record(fit_mesh(mesh, meshes.convex_decomposition(mesh, cache_dir), settings))
        meshes.store_json("sqfit", key, found, cache_dir)
    return _from_record(found)
