"""MetaGraspNet-style occlusion order records: per view, and the gravity layout per scene.

Per object: its id (instance_id), occlusion, layer, and its parents (occluders) and children
(objects it covers), each with ``edge_size`` (pixels) and ``depth_diff`` (metres, occluded minus
occluder; MetaGraspNet stored centimetres).
"""

from __future__ import annotations

from generator.labels.layout import OcclusionEdge


def order_objects(instance_ids: list[int], occlusion: list[float], layers: list[int],
                  edges: list[OcclusionEdge], extra: list[dict] | None = None) -> list[dict]:
    objects = []
    for k, instance_id in enumerate(instance_ids):
        def links(pairs):
            return [{"id": instance_ids[other], "edge_size": e.pixels, "depth_diff": round(e.depth_diff, 6)}
                    for other, e in pairs]

        record = {
            "id": instance_id,
            "occlusion": occlusion[k],
            "layer": layers[k],
            "parents": links((e.occluder, e) for e in edges if e.occluded == k),
            "children": links((e.occluded, e) for e in edges if e.occluder == k),
        }
        if extra:
            record.update(extra[k])
        objects.append(record)
    return objects
