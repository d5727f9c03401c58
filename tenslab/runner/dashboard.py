"""The rerun dashboard of a run: journal records -> recording.rrd (and a live viewer with --spawn).

A sink of the executor, and a pure function of the journal: `rebuild` writes the same
recording from a run folder's journal (after a crash, or on resume, where the first
attempt's recording is replayed before the run goes on).

Entities (lengths in cm, as a person reads them; docs/run-folder.md lists them):

    robot/predicted/{rods,cables}   the solver's shape, cables coloured by tension
    robot/measured/{rods,cables}    a shape fitted to the measured lengths (mocap: the capture)
    robot/ground/{base,axis,gcom}   ground scene only: base polygon, rotation axis, GCoM
    lengths/<edge>/{predicted,measured}   one series per edge
    error/<edge>                    |measured - predicted| / predicted x 100
    tension/<edge>/{predicted,measured}   N (measured where the firmware estimates it)
    actuator/<edge>/{commanded,actual}    cm: what the run commanded, where the actuator is
    table3/{table,error_percent}    every stage measured: its Table 3 (markdown; bars in the table's order)
    table3/deformation/{table,bars} deformations only (what the paper tabulates): the "Table 3 at a
                                    glance" tab, bars named by edge beside the paper's 5.25 % maximum
    stage                           the stage in progress, a state timeline above every time plot
    heuristic/{predicted,measured}  ground scene only, cm
    robot/track/landings            a mark at each step's landing: green where the robot
                                    reached the predicted polygon, red where it did not
    events                          stages, settling, faults, predicted landings (and reached)
    report                          the run's report.md, at the end

Per edge one colour: the prediction (or command) a solid line, the measurement points on it
(rerun 0.41's series lines have no dash pattern). The views group the edges by the robot's
polygons (six-rod: its 8 closed triangles, 3 edges each), so no plot holds more than 8 series;
each view's title names its edges' colours, so the plots need no legend over them. In 3D the
prediction's cables run blue (slack: grey) to purple with tension, the measured shape is
orange throughout. On the floor (the plant) a 1 m ruler and the track's estimated distance.
"""

from __future__ import annotations

import datetime

import numpy as np

from ..experiments.schema import GROUND_SCENES
from ..relax.scene import ground_frame
from .records import Kind
from .shape import align, fit_to_lengths
from .store import per_edge
from .track import Track, rigid_frame

ROD_COLOUR = (90, 90, 100)
MEASURED_ROD_COLOUR = (230, 140, 30)
SLACK_COLOUR = (170, 170, 170)
LANDING_COLOURS = {True: (40, 170, 60), False: (220, 30, 30)}  # reached the predicted polygon, or not
TIMELINE_SEQ, TIMELINE_TIME = "journal", "time"


# distinct within a group (matplotlib's tab10): a group never holds more than 4 edges
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))
PALETTE_NAMES = ("blue", "orange", "green", "red")
PREDICTED_LOW, PREDICTED_HIGH = (40, 110, 230), (130, 40, 170)  # predicted cables: blue to purple with tension
MEASURED_CABLE_COLOUR = (240, 150, 20)  # the measured shape: orange, never a tension colour
PAPER_MAX_PERCENT = 5.25  # docs/paper.md "Validation on hardware (Table 3)": the hardware's largest error
BAR_UNITS_PER_PERCENT = 2.0  # the named bars' height scale (their 2D view keeps x and y alike)
ROBOT_VIEW_NAME = "robot: predicted (grey rods, cables blue to purple with tension), measured (orange)"
STAGE_COLOURS = {"rest": (150, 150, 150), "deformation": (214, 39, 40), "rotation": (255, 127, 14),
                 "strike": (148, 103, 189), "recovery": (44, 160, 44), "end": (60, 60, 60)}
GROUP_SIZE = 4  # edges left over by the polygons go in groups of this many


def edge_groups(robot, numbering=None) -> list[tuple[str, list[int]]]:
    """Every edge in exactly one group: the robot's outer polygons in order (a polygon takes its
    cables not yet taken), then what is left, GROUP_SIZE at a time. (name, edge indices)."""
    taken, groups = set(), []
    for kind, polygons in robot.polygons.items():
        for poly in polygons:
            members = []
            for a, b in zip(poly, poly[1:] + poly[:1]):
                e = _edge_of(robot, a, b)
                if e is not None and e not in taken:
                    members.append(e)
            if members and len(members) <= GROUP_SIZE:
                taken.update(members)
                nodes = "-".join(str(robot.label(n, numbering)) for n in poly)
                groups.append((f"{kind.replace('_', ' ')} {nodes}", members))
    rest = [e for e in range(robot.n_edges) if e not in taken]
    for i in range(0, len(rest), GROUP_SIZE):
        chunk = rest[i:i + GROUP_SIZE]
        groups.append((", ".join(robot.edge_name(e, numbering) for e in chunk), chunk))
    return groups


def group_title(group: str, members: list[int], names: list[str]) -> str:
    """A plot's title: its group and each edge's colour, in place of a legend over the plot."""
    return f"{group}: " + ", ".join(f"{names[e]} {PALETTE_NAMES[i]}" for i, e in enumerate(members))


def _edge_of(robot, a: int, b: int) -> int | None:
    hits = np.flatnonzero(((robot.edges[:, 0] == a) & (robot.edges[:, 1] == b))
                          | ((robot.edges[:, 0] == b) & (robot.edges[:, 1] == a)))
    return int(hits[0]) if len(hits) else None


def tabs(scene: str, robot=None, numbering=None) -> list:
    """The dashboard's tabs, in order (`tenslab view --tab` picks one by its name)."""
    import rerun as rr
    import rerun.blueprint as rrb
    tabs = []
    if robot is not None:
        groups = edge_groups(robot, numbering)
        names = robot.edge_names(numbering)

        def grid(root: str, title: str, unit: str):
            # no legend over the plot: the title names each edge's colour (hovering names a series)
            views = [rrb.TimeSeriesView(origin=root, name=group_title(group, members, names),
                                        plot_legend=rrb.PlotLegend(visible=False),
                                        contents=[f"+ /{root}/{rr.escape_entity_path_part(names[e])}/**"
                                                  for e in members])
                     for group, members in groups]
            return rrb.Vertical(rrb.StateTimelineView(origin="stage", name="stage"), rrb.Grid(*views),
                                row_shares=[1, 12], name=f"{title} ({unit})" if unit else title)

        tabs += [grid("lengths", "edge lengths: predicted line, measured points", "cm"),
                 grid("error", "error % (|measured - predicted| / predicted)", ""),
                 grid("tension", "tensions: predicted line, measured points", "N"),
                 grid("actuator", "actuators: commanded line, actual points", "cm")]
    else:
        tabs += [rrb.TimeSeriesView(origin="lengths", name="edge lengths (cm)"),
                 rrb.TimeSeriesView(origin="error", name="error % (|measured - predicted| / predicted)")]
    if scene in GROUND_SCENES:
        tabs.append(rrb.Vertical(rrb.StateTimelineView(origin="stage", name="stage"),
                                 rrb.TimeSeriesView(origin="heuristic", name="heuristic (cm)",
                                                    plot_legend=rrb.PlotLegend(corner="RightBottom")),
                                 row_shares=[1, 12], name="heuristic (cm)"))
    n_bars = robot.n_edges if robot is not None else 24
    tabs.append(rrb.Vertical(
        rrb.Spatial2DView(origin="table3/deformation/bars",
                          name=f"error % per edge at the deformation; line: the paper's max {PAPER_MAX_PERCENT} %",
                          visual_bounds=rrb.VisualBounds2D(
                              x_range=[-0.5, n_bars + 0.5],
                              y_range=[-(PAPER_MAX_PERCENT + 1.5) * BAR_UNITS_PER_PERCENT, 1.5])),
        rrb.TextDocumentView(origin="table3/deformation/table", name="predicted vs measured per edge (deformation)"),
        name="Table 3 at a glance", row_shares=[1, 2]))
    tabs.append(rrb.Vertical(rrb.BarChartView(origin="table3/error_percent",
                                              name="error % per edge (bar i: the table's row i)",
                                              plot_legend=rrb.PlotLegend(visible=False)),
                             rrb.TextDocumentView(origin="table3/table", name="predicted vs measured per edge"),
                             name="every stage (scrub the time line)", row_shares=[1, 2]))
    tabs.append(rrb.TextDocumentView(origin="report", name="report"))
    return tabs


def blueprint(scene: str, robot=None, numbering=None, active_tab: int | str = 0):
    import rerun.blueprint as rrb
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="robot", name=ROBOT_VIEW_NAME),
                         rrb.TextLogView(origin="events", name="events"), row_shares=[3, 1]),
            rrb.Tabs(*tabs(scene, robot, numbering), active_tab=active_tab),
            column_shares=[1, 2]),
        # following: a live run shows its latest stage; a finished one opens at its end (every
        # stage's Table 3 a scrub back along the time line)
        rrb.TimePanel(timeline=TIMELINE_TIME, play_state="following", state="collapsed"),
        collapse_panels=True)


class Dashboard:
    def __init__(self, path, robot, numbering, scene: str, recording_id: str, spawn: bool = False,
                 active_tab: int = 0):
        import rerun as rr
        self.rr, self.robot, self.scene = rr, robot, scene
        self.edges = robot.edge_names(numbering)
        self.numbering = numbering
        self.settled: dict | None = None  # the settled record of the stage in progress
        self.unit: dict | None = None  # the unit_start record of the step in progress
        self.path = str(path)
        self.rec = rr.RecordingStream("tenslab", recording_id=recording_id)
        self._memory = None  # the stream, when the disk had no room for a file sink
        bp = blueprint(scene, robot, numbering, active_tab=active_tab)
        self.spawned = spawn and _spawn_viewer(self.rec)
        if not _room_for_a_recording(self.path):
            # rerun 0.41's file sink blocks forever once a write fails with ENOSPC, which would
            # hang the run instead of letting it stop the robot and say "disk full": keep the
            # stream in memory and write the file whole at the end (an ENOSPC there is an OSError).
            self._memory = self.rec.memory_recording()
            self.rec.send_blueprint(bp)
        elif self.spawned:  # the file and the viewer get the same stream
            self.rec.set_sinks(rr.FileSink(self.path), rr.GrpcSink(), default_blueprint=bp)
        else:
            self.rec.save(self.path, default_blueprint=bp)
        self._static()
        self.prediction: dict | None = None  # the prediction record of the stage in progress
        self.frame = None  # ground scene: (rotation, origin) of the predicted shape
        self.track = Track()  # the robot on the floor, from the stance records (runner/track.py)
        self.centres: list = []  # [x, y] of the robot's centre at each stance: its track
        self.travelled_m: float | None = None  # the host's estimate at the last stance
        self.landings: list = []  # (point, colour, label) of each step's landing checked (runner/landing.py)

    def _static(self) -> None:
        rr = self.rr
        self.rec.log("robot", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log("stage", rr.StateConfiguration(values=list(STAGE_COLOURS), labels=list(STAGE_COLOURS),
                                                    colors=list(STAGE_COLOURS.values())), static=True)
        colour = {}
        for _, members in edge_groups(self.robot, self.numbering):
            colour.update({e: PALETTE[i] for i, e in enumerate(members)})
        for e, name in enumerate(self.edges):
            part, c = rr.escape_entity_path_part(name), colour[e]
            for root, model, measured, unit in (("lengths", "predicted", "measured", ""),
                                               ("tension", "predicted", "measured", " N"),
                                               ("actuator", "commanded", "actual", " cm")):
                self.rec.log(f"{root}/{part}/{model}", rr.SeriesLines(colors=c, widths=2.0, names=f"{name} {model}{unit}"),
                             static=True)
                self.rec.log(f"{root}/{part}/{measured}",
                             rr.SeriesPoints(colors=c, markers="circle", marker_sizes=2.5,
                                             names=f"{name} {measured}{unit}"), static=True)
            self.rec.log(f"error/{part}", rr.SeriesLines(colors=c, widths=1.5, names=f"{name} error %"), static=True)

    # -- the sink --------------------------------------------------------------------------
    def handle(self, r: dict) -> None:
        self.rec.set_time(TIMELINE_SEQ, sequence=r["seq"])
        if r.get("t") is not None:
            self.rec.set_time(TIMELINE_TIME, timestamp=r["t"])
        elif r.get("time"):
            self.rec.set_time(TIMELINE_TIME, timestamp=datetime.datetime.fromisoformat(r["time"]))
        kind = r["kind"]
        if kind == Kind.PREDICTION:
            self._prediction(r)
        elif kind == Kind.SAMPLE:
            self._sample(r)
        elif kind == Kind.STANCE:
            self._stance(r)
        elif kind == Kind.LANDING:
            self._landing(r)
        if kind in (Kind.STAGE, Kind.SETTLED, Kind.FAULT, Kind.LINK, Kind.EVENT, Kind.STOPPED, Kind.UNIT_START, Kind.RUN_END,
                    Kind.COMPARISON, Kind.WRONG_BASE, Kind.LANDING):
            self._event(r)
        if kind == Kind.UNIT_START:
            self.unit = r
        elif kind == Kind.STAGE:
            self.settled = None
            self.rec.log("stage", self.rr.StateChange(state=r["stage"]))
        elif kind == Kind.RUN_END:
            self.rec.log("stage", self.rr.StateChange(state="end"))
        elif kind == Kind.SETTLED:
            self.settled = r
        elif kind == Kind.COMPARISON:
            self._table3(r)

    def _prediction(self, r: dict) -> None:
        self.prediction = r
        x = np.asarray(r["positions_m"], dtype=float)
        self.frame = None
        if self.track.world is not None:  # the robot's stance is known: drawn where it actually is
            self.frame = rigid_frame(x, self.track.place(x))
        elif self.scene in GROUND_SCENES and r.get("base"):
            self.frame = ground_frame(x, r["base"], r.get("axis"))
        self._shape("robot/predicted", x, per_edge(r["tensions_N"], len(self.edges)), ROD_COLOUR)
        if self.frame is not None and r.get("base"):  # a form-finding prediction has no base, even on the floor
            self._ground(x, r)

    def _stance(self, r: dict) -> None:
        """The robot on new nodes (a roll): the world frame follows it, its track grows."""
        world = np.asarray(r["positions_m"], dtype=float)
        self.track.world = world
        self.track.stances.append(tuple(self.robot.node(n, self.numbering) for n in r["nodes"]))
        self.centres.append([*r["centre_m"], 0.0])
        self.travelled_m = r.get("travelled_m")
        if self.prediction is not None:
            x = np.asarray(self.prediction["positions_m"], dtype=float)
            self.frame = rigid_frame(x, world)
            self._shape("robot/predicted", x, per_edge(self.prediction["tensions_N"], len(self.edges)), ROD_COLOUR)
        rr = self.rr
        self.rec.log("robot/track", rr.LineStrips3D([self.centres], radii=0.004, colors=(90, 90, 90)))
        self.rec.log("robot/track/stances", rr.Points3D(self.centres, radii=0.01, colors=(90, 90, 90)))
        self._floor(world)

    def _landing(self, r: dict) -> None:
        """A mark on the track where the step landed: green as predicted, red not, grey unknown."""
        if r["agrees"] is not None:
            self.landings.append(([*self.centres[-1][:2], 0.0] if self.centres else [0.0, 0.0, 0.0],
                                  LANDING_COLOURS[bool(r["agrees"])],
                                  f"step {r['unit']}: reached {r['reached']}, predicted {r['predicted']}"))
        if self.landings:
            points, colours, labels = zip(*self.landings)
            self.rec.log("robot/track/landings", self.rr.Points3D(points, radii=0.02, colors=colours, labels=labels))

    def _floor(self, world) -> None:
        """The floor: a grey square around the robot's track (rerun draws no ground of its own)."""
        points = np.vstack([world[:, :2], np.asarray(self.centres)[:, :2]])
        centre = (points.max(axis=0) + points.min(axis=0)) / 2
        half = float(np.max(points.max(axis=0) - points.min(axis=0))) / 2 + 0.3
        self.rec.log("robot/floor", self.rr.Boxes3D(centers=[[centre[0], centre[1], -0.001]],
                                                    half_sizes=[[half, half, 0.001]], colors=(200, 200, 200, 120),
                                                    fill_mode="solid"))
        self._ruler(centre - half)

    def _ruler(self, corner) -> None:
        """A 1 m ruler along the floor's edge, a tick every 10 cm, and the track's distance (an estimate)."""
        rr = self.rr
        x0, y0 = float(corner[0]) + 0.05, float(corner[1]) + 0.05
        strips = [[[x0, y0, 0.0], [x0 + 1.0, y0, 0.0]]]
        strips += [[[x0 + k / 10, y0, 0.0], [x0 + k / 10, y0 + (0.04 if k % 5 == 0 else 0.02), 0.0]] for k in range(11)]
        self.rec.log("robot/floor/scale", rr.LineStrips3D(strips, radii=0.002, colors=(40, 40, 40)))
        self.rec.log("robot/floor/scale/labels", rr.Points3D(
            [[x0, y0 + 0.06, 0.0], [x0 + 0.5, y0 + 0.06, 0.0], [x0 + 1.0, y0 + 0.06, 0.0]], radii=0.001,
            labels=["0", "50 cm", "1 m"], show_labels=True, colors=(40, 40, 40)))
        if self.centres and self.travelled_m is not None:  # the report's figure, said the same way
            self.rec.log("robot/track/distance", rr.Points3D(
                [self.centres[-1]], radii=0.001, show_labels=True, colors=(90, 90, 90),
                labels=[f"~{self.travelled_m * 100:.1f} cm travelled (estimate from the ground contacts)"]))

    def _sample(self, r: dict) -> None:
        rr, n = self.rr, len(self.edges)
        predicted, measured = per_edge(r["predicted_m"], n), per_edge(r["measured_m"], n)
        errors = per_edge(r["error_percent"], n)
        series = {"tension/{}/predicted": per_edge(r.get("predicted_tension_N"), n),
                  "tension/{}/measured": per_edge(r.get("tension_N"), n),
                  "actuator/{}/commanded": per_edge(r.get("commanded_m"), n) * 100.0,
                  "actuator/{}/actual": per_edge(r.get("actuator_m"), n) * 100.0}
        for e, name in enumerate(self.edges):
            part = rr.escape_entity_path_part(name)
            self.rec.log(f"lengths/{part}/predicted", rr.Scalars(predicted[e] * 100.0))
            if np.isfinite(measured[e]):
                self.rec.log(f"lengths/{part}/measured", rr.Scalars(measured[e] * 100.0))
                self.rec.log(f"error/{part}", rr.Scalars(errors[e]))
            for path, values in series.items():
                if np.isfinite(values[e]):  # an edge without that sensor has no series, not a zero
                    self.rec.log(path.format(part), rr.Scalars(values[e]))
        if r["phase"] == "measure" and self.prediction is not None and np.isfinite(measured).any():
            self._measured_shape(r, measured)

    def _measured_shape(self, r: dict, measured) -> None:
        x0 = np.asarray(self.prediction["positions_m"], dtype=float)
        if r.get("positions_m"):
            x = align(np.asarray(r["positions_m"], dtype=float), x0)  # motion capture: the capture itself
        else:
            x = fit_to_lengths(self.robot, measured, x0)
        self._shape("robot/measured", x, None, MEASURED_ROD_COLOUR, radius=0.004)
        if self.frame is not None and self.prediction.get("base"):
            gcom = self._place(x).mean(axis=0)
            self.rec.log("robot/ground/gcom_measured", self.rr.Points3D([[gcom[0], gcom[1], 0.0]], radii=0.012,
                                                                        colors=MEASURED_ROD_COLOUR))
            self.rec.log("heuristic/measured", self.rr.Scalars(self._heuristic(x) * 100.0))

    def _heuristic(self, x) -> float:
        """Signed distance of the GCoM from the rotation axis in the ground frame (docs/paper.md heuristic)."""
        from ..policies.heuristic import candidates, evaluate
        p = self.prediction
        cand = candidates(self.robot, base=p["base"], axis=p["axis"])
        return float(evaluate(np.asarray(x)[None], cand).value[0])

    def _place(self, x) -> np.ndarray:
        if self.frame is None:
            return np.asarray(x) - np.asarray(self.prediction["positions_m"]).mean(axis=0)
        rotation, origin = self.frame
        return (np.asarray(x) - origin) @ rotation

    def _shape(self, entity: str, x, tensions, rod_colour, radius=0.006) -> None:
        rr, robot = self.rr, self.robot
        w = self._place(x)
        self.rec.log(f"{entity}/rods", rr.LineStrips3D(w[robot.rods], radii=radius * 1.6, colors=rod_colour))
        colours = (np.tile(np.array(MEASURED_CABLE_COLOUR, dtype=np.uint8), (len(self.edges), 1))
                   if tensions is None else tension_colours(tensions, rod_colour))
        self.rec.log(f"{entity}/cables", rr.LineStrips3D(w[robot.edges], radii=radius * 0.5, colors=colours,
                                                          labels=self.edges, show_labels=False))

    def _ground(self, x, r: dict) -> None:
        rr = self.rr
        w = self._place(x)
        base = list(r["base"])
        self.rec.log("robot/ground/base", rr.LineStrips3D([w[base + base[:1]]], radii=0.005, colors=(40, 160, 60)))
        if r.get("axis"):
            self.rec.log("robot/ground/axis", rr.LineStrips3D([w[list(r["axis"])]], radii=0.008, colors=(200, 40, 40)))
        gcom = w.mean(axis=0)
        self.rec.log("robot/ground/gcom", rr.Points3D([[gcom[0], gcom[1], 0.0]], radii=0.012, colors=(40, 90, 220)))
        if r.get("heuristic_m") is not None:
            self.rec.log("heuristic/predicted", rr.Scalars(r["heuristic_m"] * 100.0))

    def _table3(self, c: dict) -> None:
        """The stage's Table 3 (report.md's table: predicted, measured, error % per edge) and its
        errors as bars, logged at the comparison: scrubbing the time line shows every stage's."""
        from .report import deformation_table
        p = self.prediction
        if p is None or (p.get("unit"), p.get("stage"), p.get("part")) != (c.get("unit"), c.get("stage"), c.get("part")):
            return
        errors = per_edge(c["error_percent"], len(self.edges))
        head = f"## Step {c.get('unit')}, {c.get('stage')}" + (f" ({c['policy']})" if c.get("policy") else "")
        table = deformation_table({"prediction": p, "comparison": c, "settled": self.settled}, c.get("part"), self.edges,
                             self.unit or {"parts": [c.get("policy")]})
        self.rec.log("table3/table", self.rr.TextDocument("\n".join([head, ""] + table), media_type="text/markdown"))
        self.rec.log("table3/error_percent", self.rr.BarChart(np.nan_to_num(errors), color=(214, 39, 40),
                                                              abscissa=np.arange(1, len(errors) + 1)))
        if c.get("stage") == "deformation":  # what the paper tabulates: the tab's content, last one kept
            self.rec.log("table3/deformation/table", self.rr.TextDocument("\n".join([head, ""] + table),
                                                                          media_type="text/markdown"))
            self._named_bars(errors)

    def _named_bars(self, errors) -> None:
        """Error % per edge as bars named by their edge (a 2D view: y up is -y), with the paper's
        largest error (5.25 %) and this stage's as labelled lines."""
        rr, y = self.rr, BAR_UNITS_PER_PERCENT
        e = np.nan_to_num(np.asarray(errors, dtype=float))
        n = len(e)
        self.rec.log("table3/deformation/bars/edges", rr.Boxes2D(
            mins=[[i + 0.1, -v * y] for i, v in enumerate(e)], sizes=[[0.8, max(v * y, 1e-3)] for v in e],
            labels=[f"{name} {v:.2f} %" for name, v in zip(self.edges, e)], show_labels=True,
            colors=[(214, 39, 40)] * n))
        self.rec.log("table3/deformation/bars/paper_max", rr.LineStrips2D(
            [[[0, -PAPER_MAX_PERCENT * y], [n, -PAPER_MAX_PERCENT * y]]], colors=(60, 60, 60), radii=0.05,
            labels=[f"the paper's max {PAPER_MAX_PERCENT} % (its hardware against its simulation)"], show_labels=True))
        top = float(e.max()) if n else 0.0
        self.rec.log("table3/deformation/bars/max", rr.LineStrips2D(
            [[[0, -top * y], [n, -top * y]]], colors=(214, 39, 40), radii=0.03,
            labels=[f"tenslab's max {top:.2f} %"], show_labels=True))
        self.rec.log("table3/deformation/bars/axis", rr.LineStrips2D(
            [[[0, 0], [n, 0]]] + [[[0, -p * y], [-0.3, -p * y]] for p in range(0, 7)], colors=(120, 120, 120),
            radii=0.02, labels=["0 %"] + [f"{p} %" for p in range(0, 7)], show_labels=True))

    def _event(self, r: dict) -> None:
        text, level = event_text(r)
        self.rec.log("events", self.rr.TextLog(text, level=level))

    def close(self, report: str | None = None) -> None:
        if report:
            self.rec.log("report", self.rr.TextDocument(report, media_type="text/markdown"), static=True)
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # the viewer went away; the file sink has what it got
            _warn(f"the rerun viewer could not be reached ({exc}); if {self.path} is incomplete, "
                  f"`tenslab report RUN --recording` rebuilds it from the journal")
        if self._memory is not None:
            from ..fileio import write_atomic
            write_atomic(self.path, self._memory.drain_as_bytes())
        self.rec.disconnect()


def viewer_executable() -> str:
    """The `rerun` viewer pip installs beside this Python, also when the venv is not on PATH."""
    import shutil
    import sys
    from pathlib import Path
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def _spawn_viewer(rec) -> bool:
    """Start a rerun viewer; False (and a warning) where none can start, e.g. without a display."""
    import rerun as rr
    missing = no_display()
    if missing:  # said at once: the viewer would try for ~22 s, logging rerun ERRORs, then fail
        _warn(f"cannot start a rerun viewer: {missing}; the recording is saved to the run folder only "
              f"(open it later with `rerun RUN/recording.rrd`)")
        return False
    try:
        rr.spawn(connect=False, hide_welcome_screen=True, executable_path=viewer_executable(), recording=rec)
        return True
    except Exception as exc:  # noqa: BLE001 (no viewer is no reason to lose a run)
        _warn(f"cannot start a rerun viewer ({exc}); the recording is saved to the run folder only")
        return False


def no_display(environ=None) -> str | None:
    """Why no viewer window can open here (None: it can): a Linux/BSD desktop needs an X11 or
    Wayland display; macOS and Windows always have one."""
    import os
    import sys
    env = os.environ if environ is None else environ
    if sys.platform.startswith(("darwin", "win")) or env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"):
        return None
    return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set: an ssh session or a headless machine?)"


MIN_FREE_BYTES = 16 * 2**20  # a recording of a long run takes a few MiB


def _room_for_a_recording(path: str) -> bool:
    import os
    import shutil
    try:
        return shutil.disk_usage(os.path.dirname(os.path.abspath(path))).free >= MIN_FREE_BYTES
    except OSError:
        return False


def _warn(text: str) -> None:
    import sys
    print(f"tenslab: warning: {text}", file=sys.stderr)


def tension_colours(tensions, fallback) -> np.ndarray:
    """Blue (low) to purple (high) over the tensions present (never the measured shape's orange);
    grey where slack; fallback if unknown."""
    t = np.asarray(tensions, dtype=float)
    if not np.isfinite(t).any():
        return np.tile(np.array(fallback, dtype=np.uint8), (len(t), 1))
    top = max(float(np.nanmax(t)), 1e-9)
    s = np.clip(np.nan_to_num(t) / top, 0.0, 1.0)[:, None]
    colours = (1 - s) * np.array(PREDICTED_LOW) + s * np.array(PREDICTED_HIGH)
    colours[~(t > 0)] = SLACK_COLOUR
    return colours.astype(np.uint8)


def event_text(r: dict) -> tuple[str, str]:
    kind = r["kind"]
    where = f"step {r.get('unit')}" + (f" {r['stage']}" if r.get("stage") else "")
    if kind == Kind.FAULT:
        return f"{where}: FAULT in {r['action']}: {r['error']}: {r['message']} -> {r['outcome']}", "ERROR"
    if kind == Kind.LINK:
        return f"{where}: link trouble during {r['action']} (recovered by the link): {r['text']}", "WARN"
    if kind == Kind.STOPPED:
        return f"stopped: {r['reason']}; robot: {r['safe_state']}", "WARN"
    if kind == Kind.SETTLED:
        if r["settled"]:
            return f"{where}: settled in {r['seconds']:.2f} s", "INFO"
        return f"{where}: {r.get('text', 'not settled')}", "WARN"
    if kind == Kind.COMPARISON:
        if r["max_percent"] is None:
            return f"{where}: nothing measured", "INFO"
        return (f"{where}: error max {r['max_percent']:.2f} %, mean {r['mean_percent']:.2f} %, "
                f"rms {r['rms_percent']:.2f} % over {r['n_edges']} edges"), "INFO"
    if kind == Kind.UNIT_START:
        return f"step {r['unit']}: {r['name']} ({', '.join(r['parts'])})", "INFO"
    if kind == Kind.RUN_END:
        return f"run {r['status']}" + (f": {r['reason']}" if r.get("reason") else ""), "INFO"
    if kind == Kind.EVENT:
        return f"{where}: {r['text']}", "INFO"
    if kind == Kind.WRONG_BASE:
        return f"{where}: not on the policy's base: {r['text']} -> {r['action']}", "WARN"
    if kind == Kind.LANDING:
        return f"{where}: {r['text']}", "WARN" if r["agrees"] is False else "INFO"
    return f"{where} ({r.get('policy', '')})", "DEBUG"


def rebuild(run, robot, numbering, scene: str, report: str | None = None, *, path=None, active_tab: int = 0) -> None:
    """Write the run folder's recording.rrd (or `path`) afresh from its journal, opening on `active_tab`."""
    from .store import RECORDING
    board = Dashboard(path or run.path / RECORDING, robot, numbering, scene, recording_id=run.path.name,
                      active_tab=active_tab)
    for r in run.records():
        board.handle(r)
    board.close(report)
