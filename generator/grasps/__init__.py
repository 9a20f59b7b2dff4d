"""Grasp labels (pure numpy, no bpy): suction and parallel-jaw grasp candidates per object class,
scored with analytic contact models, collision-checked in the settled pile, projected per view
and evaluated (docs/labels.md, "Grasps")."""
