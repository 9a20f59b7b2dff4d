"""Benchmark: robust superquadric fitting (EMS) speed and accuracy.

Prints one JSON line:
- one part: the median and maximum time to fit 5,000 points (4,000 surface samples with 1 mm noise
  plus 1,000 uniform outliers) of random superquadrics, and the median surface distance of the
  recovered shape to the true one;
- all YCB classes: the total time to fit every shipped YCB class from scratch (convex
  decompositions read from the cache; ``--skip-ycb`` leaves it out), with the worst Chamfer.

    .venv/bin/python bench/bench_superquadrics.py [--parts 20] [--skip-ycb]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from generator.geometry.superquadric_fit import fit_mesh, fit_superquadric  # noqa: E402
from generator.geometry.superquadrics import Superquadric  # noqa: E402


def random_case(seed: int) -> tuple[Superquadric, np.ndarray]:
    rng = np.random.default_rng(seed)
    true = Superquadric(float(rng.uniform(0.1, 2.0)), float(rng.uniform(0.1, 2.0)), tuple(rng.uniform(0.02, 0.08, 3)),
                        Rotation.random(random_state=seed).as_matrix(), rng.uniform(-0.1, 0.1, 3))
    points = true.sample_surface(4000, seed=seed) + rng.normal(0.0, 0.001, (4000, 3))
    outliers = rng.uniform(points.min(axis=0), points.max(axis=0), (1000, 3))
    return true, np.vstack([points, outliers])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--parts", type=int, default=20)
    parser.add_argument("--skip-ycb", action="store_true")
    args = parser.parse_args()

    times, errors = [], []
    for seed in range(args.parts):
        true, points = random_case(1000 + seed)
        start = time.perf_counter()
        fit = fit_superquadric(points)
        times.append(time.perf_counter() - start)
        _, distance, _ = trimesh.proximity.closest_point(true.mesh(rings=96, segments=192), fit.sq.sample_surface(2000, seed=1))
        errors.append(float(np.median(distance)))
    result = {"part_points": 5000, "parts": args.parts, "part_fit_median_s": round(float(np.median(times)), 3),
              "part_fit_max_s": round(max(times), 3), "surface_error_median_mm": round(1000 * float(np.median(errors)), 3),
              "surface_error_max_mm": round(1000 * max(errors), 3)}

    if not args.skip_ycb:
        from generator.geometry import meshes
        from generator.library import object_geometry
        from generator.library.templates import shipped_templates

        total, worst = 0.0, ("", 0.0)
        classes = [t for t in shipped_templates().values() if t.mesh is not None]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", meshes.MeshRepairWarning)
            for template in classes:
                mesh, _ = object_geometry.class_mesh(template)
                parts = meshes.convex_decomposition(mesh)
                start = time.perf_counter()
                fit = fit_mesh(mesh, parts)
                total += time.perf_counter() - start
                if fit.quality["chamfer_l1_m"] > worst[1]:
                    worst = (template.name, fit.quality["chamfer_l1_m"])
        result.update({"ycb_classes": len(classes), "ycb_fit_total_s": round(total, 1),
                       "ycb_worst_chamfer_mm": [worst[0], round(1000 * worst[1], 2)]})
    print(json.dumps(result))


if __name__ == "__main__":
    main()
