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
        rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
        bbox = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
        found.append(VisibleInstance(int(instance_id), int(count), bbox, encode_rle(mask)))
    return found
