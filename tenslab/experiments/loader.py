"""Loading an experiment file into an `Experiment`: a checked plan of what to run, nothing run yet.

Everything an experiment refers to (robot, calibration, policies, measurement files) is
loaded and checked here, before any port is opened: a bad file fails with a message naming
the key, and nothing is sent to a robot. Relative paths are relative to the experiment file.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

from ..checks import show
from ..errors import TenslabError
from ..fileio import exists
from ..model import Model
from ..relax.options import SolverOptions
from . import DATA
from .measurements import Measurements, load_measurements, load_reference
from .schema import DYNAMIC_KEYS, MAX_UNITS, SECTIONS, STEP_KEYS, STEP_KINDS, ExperimentFileError, check_table

NO_PORT = "none"


@dataclasses.dataclass(frozen=True)
class Settle:
    tolerance_m: float
    hold_s: float
    timeout_s: float
    poll_s: float
    on_timeout: str


@dataclasses.dataclass(frozen=True)
class Unit:
    """One step of the run: its policies applied in turn (each settled and measured), then recovery."""

    index: int  # 1-based over the whole run
    step: int  # 1-based index into the file's [[steps]]
    repeat: int  # 1-based
    sub: int  # primitive: step number within the primitive (1-based); 1 otherwise
    name: str
    parts: tuple  # Policy, ...
    recover: bool
    ramp_speed: float

    @property
    def key(self) -> str:
        return f"{self.step}.{self.repeat}.{self.sub}"


@dataclasses.dataclass(frozen=True)
class Experiment:
    name: str
    description: str
    source: str  # file path, or "<text>"
    text: str  # the file as written (copied into every run folder)
    base_dir: Path  # where relative paths were resolved
    robot_spec: str
    model: Model  # robot, calibration, scene and solver options: what predicts the run
    numbering: str | None
    port: str | None  # None: no robot
    settle: Settle
    measure_source: str
    measurements: Measurements | None
    reference: dict | None  # {"file", "edges": {name: {simulated_cm, measured_cm}}}: shown beside, not compared
    scene: str
    fault_retries: int
    units: tuple[Unit, ...]
    on_wrong_base: str = "stop"  # faults.on_wrong_base
    calibration_serial: str | None = None  # experiment.calibration_serial: a robot it may be applied on, on purpose
    notes: tuple[str, ...] = ()  # what a person should know of how the run differs from its file (the report's)
    measure_readings: int = 1  # measure.readings: readings averaged per measured stage

    @property
    def robot(self):
        """The robot the solver predicts with (the calibration's springs, if any)."""
        return self.model.physical

    @property
    def calibration(self) -> dict | None:
        """What the manifest records about the calibration (calibration.files.manifest_entry + "file")."""
        return self.model.manifest_entry()

    @property
    def true_actuation(self):
        """Commanded d -> true actuator lengths under the calibration (None: the same)."""
        return self.model.true_actuation_map

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    def summary(self) -> dict:
        """What a run manifest records about the experiment."""
        return {"name": self.name, "file": self.source, "sha256": self.sha256, "robot": self.robot_spec,
                "port": self.port, "calibration": self.calibration, "scene": self.scene,
                "measure": {"source": self.measure_source,
                            "file": getattr(self.measurements, "source", None), "readings": self.measure_readings},
                "reference": self.reference,
                "units": [{"key": u.key, "name": u.name, "parts": [p.name for p in u.parts]} for u in self.units]}


def shipped_experiments() -> list[str]:
    return sorted(p.stem for p in DATA.glob("*.toml"))


def experiment_path(name_or_path: str | Path) -> Path:
    text = str(name_or_path)
    if text in shipped_experiments():
        return DATA / f"{text}.toml"
    path = Path(text)
    if not exists(path):
        raise ExperimentFileError(f"unknown experiment {show(text)}: not a shipped experiment "
                                  f"({', '.join(shipped_experiments())}) and no such file")
    return path


def load_experiment(name_or_path: str | Path, *, port: str | None = None,
                    options: SolverOptions | None = None, name: str | None = None) -> Experiment:
    """A shipped experiment by name (e.g. "table3") or an experiment file; `port` overrides its
    port, `name` its name (that of its run folders).

    options: SolverOptions of the relaxations that plan motion primitives (default balanced)."""
    from ..fileio import read_text
    path = experiment_path(name_or_path)
    text = read_text(path, ExperimentFileError)
    return experiment_from_text(text, str(path), path.parent, port=port, options=options, name=name)


def _run_name(head: dict, source: str, override: str | None) -> str:
    """The name of the experiment's runs: --name, experiment.name, or the file's name made safe."""
    import re

    from ..runname import RunFolderError, check_run_name
    if override is not None:
        try:
            return check_run_name(override)
        except RunFolderError as exc:
            raise ExperimentFileError(f"--name: {exc}") from None
    if head["name"] is not None:
        try:
            return check_run_name(head["name"])
        except RunFolderError as exc:
            raise ExperimentFileError(f"{source}: key 'experiment.name': {exc}") from None
    stem = re.sub(r"[^A-Za-z0-9._-]+", "-", Path(source).stem).lstrip(".")[:100]
    return stem or "experiment"


def experiment_from_text(text: str, source: str, base_dir: Path, *, port: str | None = None,
                         options: SolverOptions | None = None, name: str | None = None) -> Experiment:
    from ..fileio import parse_toml
    data = parse_toml(text, source, ExperimentFileError)
    allowed = {*SECTIONS, "steps"}
    for table in data:
        if table not in allowed:
            raise ExperimentFileError(f"{source}: key '{table}': unknown table (allowed: {', '.join(allowed)})")
    sec = {table: check_table(data.get(table), keys, table, source) for table, keys in SECTIONS.items()}
    head = sec["experiment"]
    run_name = _run_name(head, source, name)
    model = _model(head, sec["scene"]["model"], options, base_dir, source, _roll_settings(sec["scene"], source))
    nominal, robot = model.robot, model.physical
    numbering = head["numbering"]
    if numbering is not None:
        try:
            robot.label(0, numbering)
        except TenslabError as exc:
            raise ExperimentFileError(f"{source}: key 'experiment.numbering': {exc}") from None
    measure = sec["measure"]
    measurements = _measurements(measure, robot, numbering, base_dir, source)
    reference = _reference(measure["reference"], robot, numbering, base_dir, source)
    port_url, notes = run_port(port, head["port"] or f"sim://{nominal.name}")
    units = _units(data.get("steps"), nominal, sec["motion"]["ramp_speed_m_per_s"], base_dir, source, options)
    if robot is not nominal:  # policies name the robot file's robot; they run on the calibrated model
        units = tuple(dataclasses.replace(u, parts=tuple(dataclasses.replace(p, robot=robot) for p in u.parts))
                      for u in units)
    if measure["readings"] > 1 and measure["source"] != "firmware":
        raise ExperimentFileError(f"{source}: key 'measure.readings': {measure['readings']} readings are averaged "
                                  f"from the robot's sensors only (measure.source = \"firmware\"), not from a "
                                  f"{measure['source']} file")
    if measure["source"] == "firmware" and port_url == NO_PORT:
        raise ExperimentFileError(f"{source}: key 'experiment.port': \"none\" (no robot) needs "
                                  f"measure.source = \"mocap\" or \"manual\"")
    return Experiment(
        name=run_name, description=head["description"], source=source, text=text,
        base_dir=base_dir, robot_spec=head["robot"], model=model.replace(numbering=numbering), numbering=numbering,
        port=None if port_url == NO_PORT else port_url,
        settle=Settle(**sec["settle"]), measure_source=measure["source"], measurements=measurements,
        reference=reference,
        scene=sec["scene"]["model"], fault_retries=sec["faults"]["retries"], units=units,
        on_wrong_base=sec["faults"]["on_wrong_base"], calibration_serial=head["calibration_serial"], notes=notes,
        measure_readings=measure["readings"])


def run_port(given: str | None, own: str) -> tuple[str, tuple[str, ...]]:
    """The port a run uses and the notes it makes: `given` (--port) over the file's `own`.

    A sim:// URL given without the options of the file's sim:// port takes them (its seed and
    actuator speed are what the file's ramps, settle times and dynamic scene were written for);
    the given URL's own options win. Another port (a real robot) has its own actuators: the
    options do not apply, and a note says they were dropped."""
    import urllib.parse
    if given is None or given in (own, NO_PORT):
        return own if given is None else given, ()
    theirs, mine = urllib.parse.urlsplit(own), urllib.parse.urlsplit(given)
    options = dict(urllib.parse.parse_qsl(theirs.query, keep_blank_values=True))
    if theirs.scheme.lower() != "sim" or not options:
        return given, ()
    if mine.scheme.lower() != "sim":
        return given, (f"the experiment's port {own} sets its simulated robot's options; {given} runs with its "
                       f"own actuators (their speed is not the simulated {options.get('speed', 'default')} m/s)",)
    merged = options | dict(urllib.parse.parse_qsl(mine.query, keep_blank_values=True))
    return urllib.parse.urlunsplit(mine._replace(query=urllib.parse.urlencode(merged))), ()


def _roll_settings(scene: dict, source: str):
    """The dynamic scene's RollSettings from its [scene] keys (None: not the dynamic scene)."""
    given = {key: scene[key] for key in DYNAMIC_KEYS if scene[key] is not None}
    if scene["model"] != "dynamic":
        for key in given:
            raise ExperimentFileError(f"{source}: key 'scene.{key}': only scene.model = \"dynamic\" takes it "
                                      f"(the scene is {scene['model']!r})")
        return None
    from ..physics.rolling import RollSettings
    return RollSettings(**given)


def _model(head, scene, options, base_dir, source, roll=None) -> Model:
    """The experiment's robot and calibration as one Model. The policies' lengths are
    commanded as written, through the drivers' nominal conversions (so a policy at the end of
    the range stays runnable); the model predicts with the physical springs at the
    actuators' true lengths (tenslab.model)."""
    from ..robots import load_robot
    spec = head["robot"]
    try:
        robot = load_robot(spec if not spec.endswith(".toml") else base_dir / spec)
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key 'experiment.robot': {exc}") from None
    calibration = None if head["calibration"] is None else base_dir / head["calibration"]
    try:
        return Model.load(robot, calibration=calibration, scene=scene, options=options, roll=roll)
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key 'experiment.calibration': {exc}") from None


def _data_path(file: str, base_dir: Path) -> Path:
    return DATA / "table3-edge-lengths.csv" if file == "table3" else base_dir / file


def _reference(file, robot, numbering, base_dir, source):
    if file is None:
        return None
    path = _data_path(file, base_dir)
    try:
        return {"file": str(path), "edges": load_reference(path, robot, numbering)}
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key 'measure.reference': {exc}") from None


def _measurements(measure, robot, numbering, base_dir, source):
    kind, file = measure["source"], measure["file"]
    if kind == "firmware":
        if file is not None:
            raise ExperimentFileError(f"{source}: key 'measure.file': the firmware source reads the robot's "
                                      f"sensors, it takes no file (use source = \"mocap\" or \"manual\")")
        return None
    if file is None:
        raise ExperimentFileError(f"{source}: key 'measure.file' is missing: source {kind!r} reads a CSV file")
    path = _data_path(file, base_dir)
    try:
        return load_measurements(kind, path, robot, numbering)
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key 'measure.file': {exc}") from None


def _units(steps, robot, ramp_speed, base_dir, source, options) -> tuple[Unit, ...]:
    if not isinstance(steps, list) or not steps:
        raise ExperimentFileError(f"{source}: key 'steps' is missing: give at least one [[steps]] table")
    units = []
    for s, table in enumerate(steps, start=1):
        where = f"steps[{s - 1}]"
        spec = check_table(table, STEP_KEYS, where, source)
        kinds = [k for k in STEP_KINDS if spec[k] is not None]
        if len(kinds) != 1:
            raise ExperimentFileError(f"{source}: key '{where}': give exactly one of {', '.join(STEP_KINDS)} "
                                      f"(found {', '.join(kinds) or 'none'})")
        kind = kinds[0]
        if kind != "primitive":
            for key in ("policies", "count"):
                if key in table:
                    raise ExperimentFileError(f"{source}: key '{where}.{key}': only a primitive step takes it")
        elif spec["policies"] is None:
            raise ExperimentFileError(f"{source}: key '{where}.policies' is missing: the policies the "
                                      f"primitive maps by symmetry (e.g. [\"table2-mgmc-co\", \"table1-oc\"])")
        planned = len(units) + spec["repeat"] * (spec["count"] if kind == "primitive" else 1)
        if planned > MAX_UNITS:  # checked before anything is planned or allocated for them
            raise ExperimentFileError(f"{source}: key '{where}.repeat': the run would have {planned} steps; "
                                      f"at most {MAX_UNITS} in one run")
        speed = spec["ramp_speed_m_per_s"] or ramp_speed
        names = [spec["policy"]] if kind == "policy" else spec["chain" if kind == "chain" else "policies"]
        key = "policy" if kind == "policy" else ("chain" if kind == "chain" else "policies")
        policies = [_policy(name, robot, base_dir, source, f"{where}.{key}" + ("" if kind == "policy" else f"[{n}]"))
                    for n, name in enumerate(names)]
        if kind == "primitive":
            chains = _primitive(policies, spec, robot, source, where, options)
        else:
            chains = [tuple(policies)] * spec["repeat"]
        label = spec["name"] or (spec["primitive"] if kind == "primitive" else " + ".join(names))
        for n, parts in enumerate(chains, start=1):
            repeat, sub = (1, n) if kind == "primitive" else (n, 1)
            units.append(Unit(index=len(units) + 1, step=s, repeat=repeat, sub=sub, name=label, parts=parts,
                              recover=spec["recover"], ramp_speed=speed))
    return tuple(units)


def _policy(name, robot, base_dir, source, where):
    from ..policies import load_policy
    from ..policies.files import shipped_policies
    spec = name if name in shipped_policies() else base_dir / name
    try:
        policy = load_policy(spec, robot)
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key '{where}': {exc}") from None
    return policy


def _primitive(policies, spec, robot, source, where, options):
    """The chains of mapped policies of a motion primitive, one chain per COC step."""
    from ..policies.primitives import primitive
    n_steps = spec["count"] * spec["repeat"]  # a repeated primitive carries on from where it landed
    try:
        result = primitive(policies, spec["primitive"], n_steps=n_steps, options=options)
    except TenslabError as exc:
        raise ExperimentFileError(f"{source}: key '{where}': {exc}") from None
    if not result.complete:
        raise ExperimentFileError(f"{source}: key '{where}': the {spec['primitive']} primitive cannot be "
                                  f"planned: {result.message}")
    return [tuple(policy for policy, _replay in step.parts) for step in result.steps]
