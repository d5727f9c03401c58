"""The tree is clean under ruff (pyproject.toml's [tool.ruff]); ruff is in the test extras."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_finds_nothing():
    done = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", str(ROOT)], cwd=ROOT,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


# -- the layers of docs/architecture.md ("Layers"): every import, at module level or inside a
# function (a lazy import is still an arrow), runs down a layer, never up or sideways.
import ast  # noqa: E402

PACKAGE_LAYERS = [  # lowest first; a unit imports only units of lower layers
    ("errors", "_lazy", "scenes", "checks"),
    ("fileio", "runname"),
    ("simstate",),
    ("portowner",),
    ("robots",),
    ("relax",),
    ("policies",),
    ("physics", "drivers"),
    ("calibration", "sim"),
    ("predict",),
    ("model",),
    ("experiments", "sweeps", "firmware"),
    ("runner",),
    ("cli",),
    ("__init__", "__main__"),  # the package root: the public API and `python -m tenslab`
]
RUNNER_LAYERS = [  # inside tenslab/runner/, lowest first
    ("records", "stops", "compare", "shape", "track", "landing", "predict", "plan"),
    ("store",),
    ("robot", "report", "calibration", "lifecycle"),
    ("protocols", "dashboard"),
    ("executor", "progress"),
    ("session",),
    ("view",),
    ("__init__",),
]
# Arrows that run up, each with its reason; nothing else may.
ALLOWED_UP = {
    ("runner.store", "runner.session"):
        "RunFolder.reconcile finishes a run killed during its finishing writes (session.finish_from_journal)",
    ("drivers.ports", "sim.protocol_sim"):
        "open_port opens sim:// by its class, lazily: pyserial's lookup would hide the simulator's ImportError",
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in (ROOT / "tenslab").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(modules: dict[str, Path]) -> list[tuple[str, str, int]]:
    """(importer, imported, line) for every import of a tenslab module by another."""
    found = []
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [f"{target}.{a.name}" for a in node.names]
                hits = [n for n in names if n in modules] or ([target] if target in modules else [])
                found += [(name, hit, node.lineno) for hit in hits if hit != name]
            elif isinstance(node, ast.Import):
                found += [(name, a.name, node.lineno) for a in node.names if a.name in modules and a.name != name]
    return found


def _unit(module: str, depth: int) -> str:
    parts = module.split(".")
    return parts[depth] if len(parts) > depth else "__init__"


def _layer_violations(imports, layers, depth, within=None) -> list[str]:
    rank = {unit: n for n, units in enumerate(layers) for unit in units}
    bad = []
    for importer, imported, line in imports:
        if within is not None and not (importer.startswith(within) and imported.startswith(within)):
            continue
        a, b = _unit(importer, depth), _unit(imported, depth)
        if a == b or imported == "tenslab" and within is None:  # the root's `__version__` is anyone's
            continue
        for unit in (a, b):
            assert unit in rank, f"{unit} is in no layer of docs/architecture.md: add it to the picture and here"
        key = (importer.removeprefix("tenslab."), imported.removeprefix("tenslab."))
        if rank[b] >= rank[a] and key not in ALLOWED_UP:
            bad.append(f"{importer} (line {line}) imports {imported}: {a} is not above {b}")
    return bad


def test_no_import_runs_up_a_layer():
    imports = _imports(_modules())
    assert len(imports) > 300
    assert not _layer_violations(imports, PACKAGE_LAYERS, 1), "\n".join(_layer_violations(imports, PACKAGE_LAYERS, 1))
    inside = _layer_violations(imports, RUNNER_LAYERS, 2, within="tenslab.runner")
    assert not inside, "\n".join(inside)


def test_the_layer_check_catches_an_arrow_up():
    """The arrows issue 22 item 11 removed would each fail the check."""
    up = [("tenslab.model", "tenslab.runner.predict", 1), ("tenslab.experiments.loader", "tenslab.runner.store", 2)]
    assert len(_layer_violations(up, PACKAGE_LAYERS, 1)) == 2
    inside = [("tenslab.runner.report", "tenslab.runner.executor", 3), ("tenslab.runner.robot", "tenslab.runner.executor", 4)]
    assert len(_layer_violations(inside, RUNNER_LAYERS, 2, within="tenslab.runner")) == 2


def test_the_old_import_paths_still_work():
    import tenslab
    from tenslab.experiments.schema import GROUND_SCENES, SCENES
    from tenslab.runner import Predictor, RunStopped
    from tenslab.runner.executor import RunStopped as executor_stop
    from tenslab.runner.executor import Terminated
    from tenslab.runner.predict import Prediction
    from tenslab.runner.store import RunFolderError, check_run_name
    assert tenslab.RunStopped is RunStopped is executor_stop and issubclass(Terminated, KeyboardInterrupt)
    assert Predictor.__module__ == Prediction.__module__ == "tenslab.predict"
    assert set(GROUND_SCENES) < set(SCENES) and issubclass(RunFolderError, tenslab.TenslabError)
    assert check_run_name("table3") == "table3"
