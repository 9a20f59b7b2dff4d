"""Difficulty steering (docs/labels.md, "Difficulty"): objects.difficulty_mix sets each scene a target
level, and the level sets how many objects of which classes drop, and from how high."""

from __future__ import annotations

import numpy as np

from generator.config import Config

# Per target level, the object count range, whether a class must repeat (levels 4-5) or every class
# be unique (1-3), and a factor on the spawn gap (drop height).
LEVEL_STEERING = {
    1: ((1, 2), False, 0.3),
    2: ((2, 4), False, 1.0),
    3: ((4, 6), False, 3.0),
    4: ((3, 5), True, 1.0),
    5: ((10, 16), True, 3.0),
}


def target_level(mix: dict[int, float], scene_id: int) -> int:
    """Deterministic largest-remainder schedule: the first n scenes follow the mix as closely as possible."""
    levels = sorted(mix)
    total = sum(mix.values())
    assigned = {level: 0 for level in levels}
    chosen = levels[0]
    for k in range(scene_id + 1):
        chosen = max(levels, key=lambda lv: (mix[lv] / total * (k + 1) - assigned[lv], -lv))
        assigned[chosen] += 1
    return chosen


def choose_classes(config: Config, rng: np.random.Generator, target: int | None) -> list[str]:
    """The classes of a scene's objects (one entry per object): objects.count of them by the class
    weights, or as the target level steers."""
    names = sorted(n for n, w in config.objects.classes.items() if w > 0)
    weights = np.array([config.objects.classes[n] for n in names], dtype=float)
    p = weights / weights.sum()
    if target is None:
        count = int(rng.integers(config.objects.count[0], config.objects.count[1] + 1))
        return [names[i] for i in rng.choice(len(names), size=count, p=p)]
    (low, high), duplicates, _ = LEVEL_STEERING[target]
    if not duplicates:
        count = min(int(rng.integers(low, high + 1)), len(names))
        return [names[i] for i in rng.choice(len(names), size=count, replace=False, p=p)]
    count = int(rng.integers(max(low, 2), high + 1))
    repeated = names[int(rng.choice(len(names), p=p))]
    return [repeated, repeated] + [names[i] for i in rng.choice(len(names), size=count - 2, p=p)]


def spawn_gap(config: Config, target: int | None) -> float:
    """objects.spawn_gap_m, scaled by the target level's drop height."""
    return config.objects.spawn_gap_m * (LEVEL_STEERING[target][2] if target else 1.0)
