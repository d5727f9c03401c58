"""The executor: carries out a plan's messages against a robot, or against the solver alone.

Every result is a record appended to a journal (a run folder's, durable, or one in memory
for a dry run) and handed to the sinks (progress display, rerun dashboard) in the same
order. A sample is recorded for every sensor reading; a reading that fails is recorded as
a fault in its place (same poll number), so the samples never have a silent gap.

How a run stops early (docs/run-folder.md, "How a run ends"):
* Ctrl-C, SIGTERM, or an aborting settle timeout: the robot is put in its safe state and
  the run is "interrupted" (or "failed") at the stage it was in; it can be resumed.
* link faults: each failed command or reading is logged with the step it hit and retried
  (commands are idempotent); after `faults.retries` failures in a row, or at once for a
  firmware refusal (e-stop, stall, reset), the run stops safely with the reason.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Iterable

import numpy as np

from ..errors import TenslabError
from .compare import error_percent, summary
from .lifecycle import SafeStop
from .plan import SKIPPED, Msg, MsgKind
from .predict import Predictor
from .records import LINK_TROUBLE, Kind, check_fields, new_record
from .robot import Reading
from .stops import RunStopped, Terminated
from .store import RunWriteError
from .track import Track

if TYPE_CHECKING:
    from ..experiments.loader import Experiment
    from .protocols import Journal, Robot, Sink



class MemoryJournal:
    """A journal that keeps records in memory (dry runs)."""

    def __init__(self):
        self._records: list[dict] = []

    def append(self, kind: Kind, **fields) -> dict:
        record = new_record(len(self._records) + 1, kind, fields)
        self._records.append(record)
        return record

    def records(self) -> list[dict]:
        return list(self._records)

    def write_manifest(self, **changes) -> None:
        pass


class Executor:
    def __init__(self, experiment: Experiment, predictor: Predictor, journal: Journal, *, robot: Robot | None = None,
                 sinks: Iterable[Sink] = (), attempt: int = 1, clock=time.monotonic, sleep=time.sleep,
                 stop: SafeStop | None = None):
        self.exp, self.predictor, self.journal, self.robot = experiment, predictor, journal, robot
        # the attempt's one stop (its session engine's, runner/lifecycle.py), journalled through record
        self.stop = stop or SafeStop(self.record)
        self.stop.record = self.record
        self.sinks, self.attempt, self.clock, self.sleep = list(sinks), attempt, clock, sleep
        self.t0 = clock()
        self.poll = 0  # sensor readings asked for, over the whole attempt
        self.failures = 0  # readings/commands failed in a row
        self.prediction = None  # of the stage in progress
        self.measured = None  # (lengths, source) of the stage in progress
        self.commanded = None  # last actuation sent, m
        self.settled = None  # did the stage in progress settle (None: not waited for)
        self.imu = None  # the IMU of the last reading (None: none, or no IMU)
        self.spread = None  # [E] m: sample standard deviation of the stage's measure.readings (None: one reading)
        self._ramp_s, self._commanded_at = 0.0, clock()
        self.position: dict = {}
        self._link: dict = {}  # the link's counters at the last look
        # where the robot stands on the floor (from its ground contacts)
        self.track = Track([p for group in experiment.robot.polygons.values() for p in group])
        self.attach(robot)

    def attach(self, robot: Robot | None) -> None:
        """The robot to run against (None: the solver alone)."""
        self.robot = robot
        self._link = robot.stats() if robot is not None else {}

    # -- the loop ------------------------------------------------------------------------
    def run(self, plan) -> None:
        """Run every message of `plan`; RunStopped or KeyboardInterrupt propagate after the safe stop."""
        handlers = {MsgKind.BEGIN: self._begin, MsgKind.PREDICT: self._predict, MsgKind.COMMAND: self._command,
                    MsgKind.SETTLE: self._settle, MsgKind.MEASURE: self._measure, MsgKind.COMPARE: self._compare,
                    MsgKind.EVENT: self._event, MsgKind.END: self._end}
        reply = None
        try:
            while True:
                try:
                    msg = plan.send(reply)
                except StopIteration:
                    return
                reply = handlers[msg.kind](msg)
        except KeyboardInterrupt as exc:
            what = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
            self.safe_stop(f"{what} during {self._where()}")
            raise
        except RunStopped as exc:
            self.safe_stop(exc.reason)
            raise
        except RunWriteError as exc:  # disk full: the robot is stopped, the run stays resumable
            self.safe_stop(str(exc))
            raise RunStopped("failed", str(exc)) from None
        except Exception as exc:  # a bug or an unforeseen failure: still leave the robot safe
            self.safe_stop(f"internal error during {self._where()}: {type(exc).__name__}: {exc}")
            raise

    def record(self, kind: Kind, **fields) -> dict:
        fields.setdefault("t", time.time())  # wall clock: one time line over every attempt of a run
        check_fields(kind, fields)
        rec = self.journal.append(kind, **fields)
        for sink in list(self.sinks):
            try:
                sink.handle(rec)
            except Exception as exc:  # noqa: BLE001 (a display is never worth a run: the journal has it all)
                self.sinks.remove(sink)
                self.record(Kind.SINK_FAILED, sink=type(sink).__name__, error=f"{type(exc).__name__}: {exc}",
                            text="dropped; `tenslab report RUN --recording` rebuilds the recording from the journal")
        return rec

    def safe_stop(self, reason: str) -> None:
        """Put the robot in its safe state and say so in the journal, once (never raises): the
        session engine's one stop (lifecycle.SafeStop), with where the run was."""
        self.stop(self.robot, reason, **self.position)

    def _where(self) -> str:
        p = self.position
        if not p:
            return "the start of the run"
        return f"step {p['unit']} ({p['name']}), stage {p['stage']}" + (f" part {p['part']}" if p.get("part") else "")

    # -- messages ------------------------------------------------------------------------
    def _begin(self, msg: Msg):
        u = msg.unit
        self.position = {"unit": u.key, "index": u.index, "name": u.name, "stage": None, "part": 0}
        self.record(Kind.UNIT_START, unit=u.key, index=u.index, step=u.step, repeat=u.repeat, sub=u.sub,
                    name=u.name, parts=[p.name for p in u.parts], recover=u.recover)
        self.journal.write_manifest(position=self.position)

    def _predict(self, msg: Msg):
        self.position.update(stage=msg.stage, part=msg.part)
        self.journal.write_manifest(position=self.position)
        self.record(Kind.STAGE, unit=msg.unit.key, stage=msg.stage, part=msg.part, policy=msg.policy.name)
        if msg.stage == "deformation" and self._check_base(msg) == "skip":
            return SKIPPED
        self.prediction = self.predictor.predict(msg.stage, msg.policy, msg.d)
        self.measured, self.settled = None, None
        self.track.reshape(self.prediction.positions)  # the robot changes shape where it stands (runner/track.py)
        self.record(Kind.PREDICTION, unit=msg.unit.key, part=msg.part, policy=msg.policy.name,
                    **self.prediction.record())
        return self.prediction

    def _check_base(self, msg: Msg) -> str | None:
        """Before a deformation: is the robot on the policy's base? On the plant a step may roll
        on past the landing the plan expects (docs/rolling.md); the ground contacts tell
        (runner/track.py). A robot without contact sensors is not checked. Returns "skip" when
        this policy is to be skipped (faults.on_wrong_base = "skip": the robot already stands
        where a later policy of the step, or the next step, starts, or where this one lands)."""
        expected = msg.policy.base
        if expected is None or self.track.stands_on(expected) is not False:
            return None
        robot, numbering = self.exp.robot, self.exp.numbering
        actual = self.track.base
        kinds = [robot.polygon_type(p) or "face" for p in (expected, actual)]
        names = [[robot.label(n, numbering) for n in p] for p in (expected, actual)]
        action = self.exp.on_wrong_base
        text = (f"step {msg.unit.key} ({msg.unit.name}), part {msg.part} ({msg.policy.name}): the robot stands on the "
                f"{kinds[1]} {names[1]}, the policy's base is the {kinds[0]} {names[0]}")
        ahead = self._ahead(msg) if action == "skip" else None
        if action == "skip":
            action = "skip" if ahead else "stop"
            text += f"; {ahead}: skipped" if ahead else "; no later policy starts there"
        self.record(Kind.WRONG_BASE, unit=msg.unit.key, stage=msg.stage, part=msg.part, policy=msg.policy.name,
                    expected=names[0], expected_kind=kinds[0], actual=names[1], actual_kind=kinds[1], action=action,
                    text=text)
        if action == "stop":
            start = msg.unit.parts[0].base
            again = f"; to go on, set it on {[robot.label(n, numbering) for n in start]} and resume" if start else ""
            raise RunStopped("failed", f"{text}: stopped before commanding it (faults.on_wrong_base = "
                                       f"\"{self.exp.on_wrong_base}\")" + again)
        return action if action == "skip" else None

    def _ahead(self, msg: Msg) -> str | None:
        """Why the robot is past this policy, if it is: it stands where the policy lands, or on the
        base of a later policy of this step or of the next step's first (None: neither)."""
        units = self.exp.units
        later = [(f"part {n} ({p.name}) starts there", p.base)
                 for n, p in enumerate(msg.unit.parts[msg.part:], start=msg.part + 1)]
        if msg.unit.index < len(units):
            nxt = units[msg.unit.index].parts[0]  # index is 1-based: the next unit
            later.append((f"step {units[msg.unit.index].key} ({nxt.name}) starts there", nxt.base))
        later.append(("it is where this policy lands", msg.policy.landing))
        return next((why for why, base in later if base is not None and self.track.stands_on(base)), None)

    def _command(self, msg: Msg):
        if self.robot is None:
            return
        d = np.asarray(msg.d, dtype=float)
        # settling is judged from the moment the ramp began, and never before it can have ended
        # (a driver may return while its firmware still ramps)
        self._commanded_at = self.clock()
        self._ramp_s = 0.0 if self.commanded is None else float(np.max(np.abs(d - self.commanded))) / msg.ramp_speed
        self._attempt(msg, "command", lambda: self.robot.command(d, msg.ramp_speed))
        self.commanded = d
        self.record(Kind.COMMAND, unit=msg.unit.key, stage=msg.stage, part=msg.part, d_m=d,
                    ramp_speed_m_per_s=msg.ramp_speed, seconds=self.clock() - self._commanded_at)

    def _settle(self, msg: Msg):
        """Read until every edge length stays within the tolerance for hold_s (or time out)."""
        if self.robot is None:
            return
        s = self.exp.settle
        start, window = self._commanded_at, []
        while True:
            reading = self._read(msg, "settle")
            now = self.clock()
            if reading is not None:
                window.append((now, reading.lengths))
                while len(window) > 1 and window[1][0] <= now - s.hold_s:
                    window.pop(0)  # keep the newest reading at least hold_s old, and all after it
                block = np.array([w[1] for w in window])
                spread = float(np.nanmax(block.max(axis=0) - block.min(axis=0)))
                held = now - window[0][0] >= s.hold_s and now - start >= self._ramp_s
                if held and spread <= s.tolerance_m and reading.moving is not True:
                    self.record(Kind.SETTLED, unit=msg.unit.key, stage=msg.stage, part=msg.part, settled=True,
                                seconds=now - start, spread_m=spread)
                    self.settled = True
                    return
            if now - start > s.timeout_s:
                self.settled = False
                self.record(Kind.SETTLED, unit=msg.unit.key, stage=msg.stage, part=msg.part, settled=False,
                            seconds=now - start, spread_m=spread if window else None,
                            text=f"not settled within {s.timeout_s:g} s")
                if s.on_timeout == "abort":
                    raise RunStopped("failed", f"step {msg.unit.key} stage {msg.stage}: the edge lengths did not "
                                               f"settle within {s.timeout_s:g} s (settle.on_timeout = \"abort\")")
                return
            self.sleep(max(0.0, s.poll_s - (self.clock() - now)))

    def _measure(self, msg: Msg):
        source = self.exp.measure_source
        self.spread = None
        if source == "firmware":
            if self.robot is not None:
                readings = []
                for n in range(self.exp.measure_readings):
                    if n:  # a poll apart, as the settling window's readings
                        self.sleep(self.exp.settle.poll_s)
                    while (reading := self._read(msg, "measure")) is None:
                        pass  # a failed reading was logged; _read stops the run once retries are used up
                    readings.append(np.asarray(reading.lengths, dtype=float))
                if len(readings) > 1:  # the stage is their mean; its spread goes with the comparison
                    self.measured = (np.mean(readings, axis=0), source)
                    self.spread = np.std(readings, axis=0, ddof=1)
            return
        found = self.exp.measurements.lookup(msg.unit.step, msg.part or None, msg.stage)
        if found is not None:
            lengths, positions = found
            self._sample(msg, "measure", Reading(lengths=lengths), source, poll=0,
                         positions=positions)

    def _compare(self, msg: Msg):
        if msg.stage == "deformation" and self.robot is not None:
            self._landing(msg)
        if self.measured is None:
            return
        lengths, source = self.measured
        errors = error_percent(lengths, self.prediction.lengths)
        self.record(Kind.COMPARISON, unit=msg.unit.key, stage=msg.stage, part=msg.part, policy=msg.policy.name,
                    source=source, predicted_m=self.prediction.lengths, measured_m=lengths,
                    error_percent=errors, settled=self.settled,
                    **summary(errors), **_averaged(self.spread, self.exp.measure_readings))

    def _event(self, msg: Msg):
        self.record(Kind.EVENT, unit=msg.unit.key, stage=msg.stage, part=msg.part, policy=msg.policy.name,
                    text=msg.text, data=msg.data)

    def _end(self, msg: Msg):
        self.record(Kind.UNIT_DONE, unit=msg.unit.key, index=msg.unit.index)
        self.journal.write_manifest(units_done=self.position.get("index"))

    # -- the robot, with faults logged ---------------------------------------------------
    def _read(self, msg: Msg, phase: str) -> Reading | None:
        self.poll += 1
        poll = self.poll
        try:
            # a settle poll reads only what settling needs where the robot offers it (poll():
            # LEN and STAT, to fit poll_s at 115200 baud); the measure phase reads everything
            read = getattr(self.robot, "poll", self.robot.read) if phase == "settle" else self.robot.read
            reading = self._attempt(msg, f"read ({phase})", read, poll=poll, retry=False)
        except _Retry:
            return None
        self._sample(msg, phase, reading, "firmware", poll)
        return reading

    def _attempt(self, msg: Msg, what: str, fn, poll: int | None = None, retry: bool = True):
        """fn(); a failure is logged as a fault of this step, then retried (or stops the run)."""
        from ..drivers.errors import DriverError, FirmwareError, LinkError
        while True:
            try:
                result = fn()
                self.failures = 0
                return result
            except DriverError as exc:
                self.failures += 1
                fatal = isinstance(exc, FirmwareError) or not isinstance(exc, LinkError)
                give_up = fatal or self.failures > self.exp.fault_retries
                self.record(Kind.FAULT, unit=msg.unit.key, stage=msg.stage, part=msg.part, poll=poll, action=what,
                            error=type(exc).__name__, message=str(exc), in_a_row=self.failures,
                            outcome="stop" if give_up else "retry")
                if give_up:
                    raise RunStopped("failed", f"step {msg.unit.key} ({msg.unit.name}), stage {msg.stage}: "
                                               f"{what} failed: {exc}") from exc
                if not retry:
                    raise _Retry() from exc
            finally:
                self._link_changes(msg, what, poll)

    def _link_changes(self, msg: Msg, what: str, poll) -> None:
        """Record what the link went through (retries, reconnects, ...) since the last look, with the step."""
        stats = self.robot.stats()
        changed = {k: stats[k] - self._link.get(k, 0) for k in LINK_TROUBLE if stats.get(k, 0) != self._link.get(k, 0)}
        self._link = stats
        if changed:
            self.record(Kind.LINK, unit=msg.unit.key, stage=msg.stage, part=msg.part, poll=poll, action=what,
                        changes=changed, text=", ".join(f"{k} +{v}" for k, v in changed.items()))

    def _sample(self, msg: Msg, phase: str, reading: Reading, source: str, poll: int, positions=None):
        predicted = self.prediction.lengths
        n = len(predicted)
        lengths = np.asarray(reading.lengths, dtype=float)
        if lengths.shape != (n,):
            raise TenslabError(f"the robot reported {lengths.size} edge lengths, the model has {n} edges")
        if phase == "measure":
            self.measured = (lengths, source)
        if reading.imu is not None:
            self.imu = reading.imu
        for ground in (*reading.stances, reading.ground):  # stances since the last poll, then the present
            if self.track.update(ground, self.prediction.positions):
                self._stance(msg)
        self.record(Kind.SAMPLE, attempt=self.attempt, elapsed_s=self.clock() - self.t0,
                    unit=msg.unit.key, step=msg.unit.step, repeat=msg.unit.repeat, sub=msg.unit.sub,
                    part=msg.part, stage=msg.stage, phase=phase, poll=poll, policy=msg.policy.name, source=source,
                    settled=self.settled if phase == "measure" else None,
                    commanded_m=self.commanded if self.robot else msg.d, actuator_m=reading.actuator,
                    predicted_m=predicted, measured_m=lengths, error_percent=error_percent(lengths, predicted),
                    tension_N=reading.tension, predicted_tension_N=self.prediction.tensions,
                    positions_m=positions, ground_nodes=None if reading.ground is None else list(reading.ground),
                    **_imu_fields(reading.imu))


    def _landing(self, msg: Msg) -> None:
        """After a deformation: where the prediction says it lands, against where the robot stands
        (its ground contacts, else its IMU; runner/landing.py). Nothing when the robot tells neither."""
        from .landing import landing_fields
        fields = landing_fields(self.exp.robot, self.exp.numbering, self.prediction, msg.policy, self.track, self.imu)
        if fields is not None:
            self.record(Kind.LANDING, unit=msg.unit.key, stage=msg.stage, part=msg.part, policy=msg.policy.name,
                        **fields)

    def _stance(self, msg: Msg) -> None:
        """A new stance: the nodes now on the floor and where the robot is (runner/track.py)."""
        robot, numbering = self.exp.robot, self.exp.numbering
        self.record(Kind.STANCE, unit=msg.unit.key, stage=msg.stage, part=msg.part, poll=self.poll,
                    nodes=[robot.label(n, numbering) for n in self.track.stances[-1]],
                    centre_m=self.track.centre, travelled_m=self.track.travelled_m, positions_m=self.track.world)


def _averaged(spread, readings: int) -> dict:
    """A comparison's fields for a stage measured as the mean of `readings` readings (none for one):
    the readings' per-edge sample standard deviation, and the mean's standard error (spread / sqrt(N))."""
    if spread is None:
        return {}
    finite = spread[np.isfinite(spread)]
    return {"readings": readings, "reading_spread_m": spread, "mean_error_m": spread / np.sqrt(readings),
            "median_reading_spread_m": float(np.median(finite)) if len(finite) else None}


def _imu_fields(imu) -> dict:
    """A sample's IMU fields (docs/run-folder.md): none without an IMU (the columns read NaN)."""
    if imu is None:
        return {}
    return {"imu_quaternion": imu.quaternion, "imu_specific_force_m_per_s2": imu.specific_force}


class _Retry(Exception):
    """A failed reading that was logged and may be tried again at the next poll."""
