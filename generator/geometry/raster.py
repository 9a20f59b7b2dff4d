"""A small z-buffer rasteriser (pure numpy) for masks of objects alone.

Samples pixel centres (u + 0.5, v + 0.5) with the OpenCV camera of docs/labels.md ("Frames and
units"); depth is planar z,
interpolated perspective-correctly (1/z is linear in screen space). Triangles are processed in
vectorised batches of equal candidate-window size, so the cost grows with the pixels covered,
not with a Python loop over triangles.
"""

from __future__ import annotations

import numpy as np

from generator.geometry.camera import project_camera

NEAR_Z = 1e-4
TWO_SIDED = "binsynth_two_sided"  # trimesh metadata key: a mesh whose back faces can show (a deformable's sheet)


def cull_back_faces(mesh) -> bool:
    """Whether the rasteriser may drop the mesh's back faces: only for closed rigid meshes, not for
    a mesh marked ``TWO_SIDED`` (an open cloth, or a bag's film folded through itself)."""
    return not mesh.metadata.get(TWO_SIDED, False)


def rasterize_depth(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int,
                    orthographic: bool = False, window: tuple[int, int, int, int] | None = None,
                    cull_back_faces: bool = True) -> np.ndarray:
    """Nearest planar depth of a mesh given in camera coordinates; ``inf`` where it does not project.

    Covers the image rows y0:y1 and columns x0:x1 of ``window`` (default: the whole image).
    With ``orthographic`` the pixel is u = fx * x + cx (K's focal lengths in pixels per metre).
    Culling back faces is only right for closed meshes with outward normals; a mesh that may be
    open or single-sided (an authored bin) is rasterised with ``cull_back_faces=False``.
    """
    y0, y1, x0, x1 = window if window is not None else (0, height, 0, width)
    depth = np.full((y1 - y0, x1 - x0), np.inf)
    tri = vertices_cam[faces]  # (T, 3, 3)
    if not orthographic:
        tri = tri[(tri[:, :, 2] > NEAR_Z).all(axis=1)]
    if cull_back_faces:  # closed, outward normals: a back face is always behind a front face
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        facing = normals[:, 2] if orthographic else np.einsum("ij,ij->i", normals, tri[:, 0])
        tri = tri[facing < 0]
    if len(tri) == 0:
        return depth
    z = tri[:, :, 2]
    uv = project_camera(K, tri, orthographic) - 0.5  # pixel-centre coordinates: centre of (i, j) is (j, i)
    u, v = uv[..., 0], uv[..., 1]
    lo_x = np.clip(np.ceil(u.min(axis=1)), x0, x1).astype(int)
    hi_x = np.clip(np.floor(u.max(axis=1)) + 1, x0, x1).astype(int)
    lo_y = np.clip(np.ceil(v.min(axis=1)), y0, y1).astype(int)
    hi_y = np.clip(np.floor(v.max(axis=1)) + 1, y0, y1).astype(int)
    size_x, size_y = hi_x - lo_x, hi_y - lo_y
    keep = (size_x > 0) & (size_y > 0)
    # Batch triangles by their candidate window, rounded up to 1, 2, 4 or a multiple of 8 pixels.
    bucket_x, bucket_y = _bucket(size_x), _bucket(size_y)
    flat = depth.reshape(-1)
    row_stride = x1 - x0
    for bx, by in set(zip(bucket_x[keep].tolist(), bucket_y[keep].tolist())):
        sel = np.flatnonzero(keep & (bucket_x == bx) & (bucket_y == by))
        for chunk in np.array_split(sel, max(1, len(sel) * bx * by // 2_000_000 + 1)):
            _splat(chunk, bx, by, u, v, z, lo_x, lo_y, hi_x, hi_y, flat, x0, y0, row_stride, orthographic)
    return depth


def _bucket(size: np.ndarray) -> np.ndarray:
    small = np.maximum(1, 2 ** np.ceil(np.log2(np.maximum(size, 1)))).astype(int)
    return np.where(size <= 4, small, -(-size // 8) * 8)


def _splat(idx, bx, by, u, v, z, lo_x, lo_y, hi_x, hi_y, flat, x0, y0, row_stride, orthographic) -> None:
    gx, gy = np.meshgrid(np.arange(bx), np.arange(by))
    px = lo_x[idx, None] + gx.reshape(1, -1)  # (n, bx*by)
    py = lo_y[idx, None] + gy.reshape(1, -1)
    ua, ub, uc = (u[idx, k, None] for k in range(3))
    va, vb, vc = (v[idx, k, None] for k in range(3))
    area = (ub - ua) * (vc - va) - (uc - ua) * (vb - va)
    # Edge functions scaled by the signed area: the pixel centre is inside when all three have the
    # triangle's orientation sign (tested without divisions; weights only for the hits).
    sign = np.sign(area)
    e_a = ((ub - px) * (vc - py) - (uc - px) * (vb - py)) * sign
    e_b = ((uc - px) * (va - py) - (ua - px) * (vc - py)) * sign
    doubled = np.abs(area)
    eps = 1e-9 * doubled
    hit = (px < hi_x[idx, None]) & (py < hi_y[idx, None]) & (e_a >= -eps) & (e_b >= -eps) & \
        (doubled - e_a - e_b >= -eps) & (doubled > 1e-12)
    rows = np.nonzero(hit)[0]
    w_a, w_b = e_a[hit] / doubled[rows, 0], e_b[hit] / doubled[rows, 0]
    z_a, z_b, z_c = (z[idx[rows], k] for k in range(3))
    if orthographic:  # depth is affine in screen space
        value = w_a * z_a + w_b * z_b + (1.0 - w_a - w_b) * z_c
    else:  # 1/z is affine in screen space
        value = 1.0 / (w_a / z_a + w_b / z_b + (1.0 - w_a - w_b) / z_c)
    pixel = ((py - y0) * row_stride + (px - x0))[hit]
    # Nearest value per pixel: sort by (pixel, depth) and keep each pixel's first entry
    # (numpy's unbuffered minimum.at is several times slower).
    order = np.lexsort((value, pixel))
    pixel, value = pixel[order], value[order]
    first = np.ones(len(pixel), bool)
    first[1:] = pixel[1:] != pixel[:-1]
    pixel, value = pixel[first], value[first]
    flat[pixel] = np.minimum(flat[pixel], value)


def to_camera(vertices_world: np.ndarray, T_cam_from_world: np.ndarray) -> np.ndarray:
    return vertices_world @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]


def mesh_depth_in_camera(vertices_world: np.ndarray, faces: np.ndarray, K: np.ndarray,
                         T_cam_from_world: np.ndarray, width: int, height: int,
                         cull_back_faces: bool = True) -> np.ndarray:
    """Full-image planar depth of one mesh alone (``inf`` where it does not project)."""
    return rasterize_depth(to_camera(vertices_world, T_cam_from_world), faces, K, width, height,
                           cull_back_faces=cull_back_faces)


def projected_window(vertices_cam: np.ndarray, K: np.ndarray, width: int, height: int):
    """(y0, y1, x0, x1) pixel window holding the projection of points in front of the camera, or None."""
    front = vertices_cam[vertices_cam[:, 2] > NEAR_Z]
    if len(front) == 0:
        return None
    u, v = project_camera(K, front).T
    x0, x1 = max(0, int(np.floor(u.min())) - 1), min(width, int(np.ceil(u.max())) + 1)
    y0, y1 = max(0, int(np.floor(v.min())) - 1), min(height, int(np.ceil(v.max())) + 1)
    return (y0, y1, x0, x1) if x0 < x1 and y0 < y1 else None

