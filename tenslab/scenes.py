"""The scenes a prediction can model (docs/architecture.md "Model only what a scene requires").

A name list with no imports, below everything that speaks of scenes: the model checks its
scene against it, the experiment schema offers it as `scene.model`, the runner draws the
ground scenes' base polygon and GCoM.
"""

SCENES = ("form-finding", "ground", "standing", "dynamic")
GROUND_SCENES = ("ground", "standing", "dynamic")  # scenes with a ground: base polygon, GCoM, heuristic, landing
