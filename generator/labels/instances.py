"""Visible instance masks from the instance map: COCO RLE, bbox and area per object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pycocotools import mask as mask_utils


@dataclass(frozen=True)
class VisibleInstance:
    instance_id: int
    area: int  # visible pixel count
    bbox: tuple[int, int, int, int]  # x, y, width, height of the visible extent (pixel edges)
    rle: dict  # COCO RLE with "counts" as str


def mask_extent(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(y0, y1, x0, x1) of the mask's True pixels (end-exclusive), or None for an empty mask."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    return int(rows[0]), int(rows[-1] + 1), int(cols[0]), int(cols[-1] + 1)


def coco_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """COCO [x, y, width, height] in pixel edges of a non-empty mask."""
    y0, y1, x0, x1 = mask_extent(mask)
    return x0, y0, x1 - x0, y1 - y0


def encode_rle(mask: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def visible_instances(instance_map: np.ndarray, min_visible_pixels: int) -> list[VisibleInstance]:
    """Every instance with at least ``min_visible_pixels`` pixels, by increasing instance_id."""
    ids, counts = np.unique(instance_map, return_counts=True)
    found = []
    for instance_id, count in zip(ids.tolist(), counts.tolist()):
        if instance_id == 0 or count < min_visible_pixels:
            continue
        mask = instance_map == instance_id
        found.append(VisibleInstance(int(instance_id), int(count), coco_bbox(mask), encode_rle(mask)))
    return found
