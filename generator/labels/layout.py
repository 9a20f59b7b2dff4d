"""Layout labels from per-object masks (docs/labels.md, "Occlusion graph", "Layers",
"Completeness", "Difficulty"): occlusion, edges, relation matrix, layers, completeness and the
difficulty level. Pure numpy on boolean masks.

Inputs per object i (same image): visible mask V_i, unoccluded-by-objects mask U_i and a depth
map of object i alone (planar z, inf where it does not project), plus the depth actually seen in
the view. Masks are (H, W) bool.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import networkx as nx
import numpy as np

from generator.labels.instances import mask_extent

LAYER_TOP, LAYER_SECONDARY, LAYER_INTERLOCK, LAYER_OTHERS = 0, 1, 2, 3
DIFFICULTY_EMPTY = 0  # a view with no annotated object: not "easy", just nothing to pick


@dataclass(frozen=True)
class OcclusionEdge:
    occluder: int  # index into the object list
    occluded: int
    pixels: int
    depth_diff: float  # median (occluded minus occluder) depth over the shared pixels, metres


def occlusion(visible: np.ndarray, unoccluded: np.ndarray) -> float:
    """p = 1 - |V| / |U|: the share of the object that other objects hide."""
    u = int(unoccluded.sum())
    return 0.0 if u == 0 else float(1.0 - visible.sum() / u)


def occlusion_edges(visible: list[np.ndarray], unoccluded: list[np.ndarray], alone_depth: list[np.ndarray],
                    seen_depth: np.ndarray, min_pixels: int) -> list[OcclusionEdge]:
    """a -> b when at least ``min_pixels`` pixels of U_b are seen as a (U_b and V_a).

    The depth difference compares b alone with the depth seen there, which is a's surface: the
    shared pixels lie in U_b outside V_b, so b's own raster covers them, while a's raster can miss a
    silhouette pixel that the (jittered) render gave to a.
    """
    boxes_u = [mask_extent(m) for m in unoccluded]
    boxes_v = [mask_extent(m) for m in visible]
    edges = []
    for b, u_b in enumerate(unoccluded):
        for a, v_a in enumerate(visible):
            window = _overlap(boxes_u[b], boxes_v[a])
            if a == b or window is None:
                continue
            shared = np.zeros_like(u_b)
            shared[window] = u_b[window] & v_a[window]
            count = int(shared.sum())
            if count >= min_pixels:
                diff = np.median(alone_depth[b][shared] - seen_depth[shared])
                edges.append(OcclusionEdge(a, b, count, float(diff)))
    return edges


def _overlap(a, b):
    if a is None or b is None:
        return None
    y0, y1, x0, x1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return (slice(y0, y1), slice(x0, x1)) if y0 < y1 and x0 < x1 else None


def relation_matrix(n: int, edges: list[OcclusionEdge]) -> np.ndarray:
    """M[a][b] = 1 if a covers b, -1 if b covers a; an interlocked pair follows the larger pixel count."""
    matrix = np.zeros((n, n), dtype=int)
    pixels = {(e.occluder, e.occluded): e.pixels for e in edges}
    for (a, b), count in pixels.items():
        reverse = pixels.get((b, a), 0)
        if count > reverse or (count == reverse and a < b):
            matrix[a, b], matrix[b, a] = 1, -1
    return matrix


def layers(n: int, edges: list[OcclusionEdge]) -> list[int]:
    """Layer per object from the occlusion graph (parent = occluder).

    Top: no parent. Secondary: one parent that is top, or one parent inside the object's own cycle
    when nothing outside the cycle covers it. Interlock: in such an uncovered cycle with two or
    more parents. Others: the rest, e.g. a -> b, b <-> c gives b and c "others": a must go first.
    """
    graph = nx.DiGraph()
    graph.add_nodes_from(range(n))
    graph.add_edges_from((e.occluder, e.occluded) for e in edges)
    component = {}
    for members in nx.strongly_connected_components(graph):
        for node in members:
            component[node] = frozenset(members)
    result = []
    for node in range(n):
        parents = set(graph.predecessors(node))
        cycle = component[node] if len(component[node]) > 1 else frozenset()
        outside_cover = any(any(p not in cycle for p in graph.predecessors(m)) for m in cycle)
        if not parents:
            result.append(LAYER_TOP)
        elif len(parents) == 1 and not (parents & cycle) and not set(graph.predecessors(next(iter(parents)))):
            result.append(LAYER_SECONDARY)
        elif cycle and not outside_cover and len(parents) == 1:
            result.append(LAYER_SECONDARY)
        elif cycle and not outside_cover and len(parents) >= 2:
            result.append(LAYER_INTERLOCK)
        else:
            result.append(LAYER_OTHERS)
    return result


def fragments(visible: np.ndarray, min_pixels: int, min_fraction: float) -> int:
    """Number of 8-connected pieces of the visible mask that are large enough to count.

    The largest piece always counts, so a visible object has at least one fragment even when
    every piece is under the thresholds.
    """
    count, _, stats, _ = cv2.connectedComponentsWithStats(visible.astype(np.uint8), connectivity=8)
    if count <= 1:
        return 0
    total = int(visible.sum())
    areas = stats[1:count, cv2.CC_STAT_AREA]
    return max(1, int(np.sum((areas >= min_pixels) & (areas >= min_fraction * total))))


def difficulty(layer_of: list[int], occlusion_of: list[float], complete: list[bool], categories: list[int],
               level1_layer_limit: int = 2) -> int:
    """The first row of the difficulty table that the view's annotated objects match; 0 for none."""
    if not layer_of:
        return DIFFICULTY_EMPTY
    unique = len(set(categories)) == len(categories)
    all_complete = all(complete)
    if unique and all_complete and all(layer < level1_layer_limit for layer in layer_of) and \
            max(occlusion_of, default=0.0) <= 0.05:
        return 1
    if all_complete and unique:
        return 2
    if unique:
        return 3
    return 4 if all_complete else 5
