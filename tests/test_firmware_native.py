"""The C reference firmware (firmware/): its unit tests and parser soak under ASan+UBSan, and
its native build behind a real pty, spoken to by tenslab's own driver over pyserial with the
stand-in plant (each edge's length is its actuator's). The native binary under test is the
sanitized one: every test ends by stopping it with SIGTERM and checking that it exited 0
with no sanitizer report."""

import os
import random
import re
import signal
import socket
import subprocess
import tempfile
import threading
import time

import pytest
import serial

from tenslab.drivers import FirmwareError, connect
from tenslab.drivers.codec import Decoder, Frame, encode
from tenslab.errors import TenslabError
from tenslab.firmware import build as fwbuild
from tenslab.firmware.config import header

SANITIZER_REPORT = re.compile(r"AddressSanitizer|LeakSanitizer|runtime error:|UndefinedBehaviorSanitizer")


@pytest.fixture(scope="module")
def binary():
    return fwbuild.build("six-rod", sanitize=True)


class Firmware:
    """The native firmware process: its pty port and its stderr."""

    def __init__(self, binary, *args):
        self.proc = subprocess.Popen([str(binary), *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        first = self.proc.stdout.readline()
        match = re.fullmatch(r"port: (/dev/pts/\d+)\n", first)
        assert match, f"first line {first!r}; stderr: {self.proc.stderr.read() if self.proc.poll() is not None else ''}"
        self.port = match.group(1)

    def stop(self) -> str:
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=10)
        assert self.proc.returncode == 0, err
        assert not SANITIZER_REPORT.search(err), err
        return err


@pytest.fixture
def firmware(binary, tmp_path):
    started = []

    def start(*args, state=None, using=None):  # (every one started is stopped, whatever the test did)
        fw = Firmware(using or binary, "--state", state or tmp_path / "state", *args)
        started.append(fw)
        return fw

    yield start
    for fw in started:
        if fw.proc.poll() is None:
            fw.stop()


class Wire:
    """Frames over a raw pyserial port (for what the driver hides: timing, damaged frames)."""

    def __init__(self, port):
        self.serial = serial.Serial(port, 115200, timeout=0.05)
        self.decoder = Decoder()
        self.unsolicited: list[Frame] = []

    def frames(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            data = self.serial.read(self.serial.in_waiting or 1)  # what is there, else wait for a byte
            for item in self.decoder.feed(data):
                assert isinstance(item, Frame), f"the firmware sent a damaged frame: {item}"
                yield item

    def request(self, frame_id, verb, *args, seconds=1.0) -> Frame:
        self.serial.write(encode(frame_id, verb, *args))
        for frame in self.frames(seconds):
            if frame.id == frame_id:
                return frame
            self.unsolicited.append(frame)
        raise AssertionError(f"no reply to {verb} #{frame_id}")

    def wait_unsolicited(self, verb, seconds) -> Frame:
        for frame in self.frames(seconds):
            if frame.verb == verb or (frame.args and frame.args[0] == verb):
                return frame
        raise AssertionError(f"no $0 {verb} in {seconds} s")

    def close(self):
        self.serial.close()


def values(frame: Frame) -> tuple:
    return tuple(a for a in frame.args if "=" not in a)


def fields(frame: Frame) -> dict:
    return dict(a.split("=", 1) for a in frame.args if "=" in a)


def test_unit_tests_and_soak_pass_under_sanitizers(tmp_path):
    proc = subprocess.run(["make", "-C", str(fwbuild.firmware_dir()), "test", f"BUILD={tmp_path}"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = re.search(r"test_core: (\d+) checks, (\d+) failed; soak: (\d+) frames \((\d+) intact\), \d+ frames out, "
                        r"(\d+) changed a target", proc.stdout)
    assert summary, proc.stdout
    checks, failed, frames, intact, moved = map(int, summary.groups())
    assert failed == 0 and checks > 150
    assert frames == 100_000 and 0 < intact < frames and moved > 1000  # the soak moved the robot, in range
    assert not SANITIZER_REPORT.search(proc.stderr), proc.stderr


def _stream(rng) -> bytes:
    """Frames, damaged frames, typed lines, junk and over-long lines, back to back."""
    out = []
    for _ in range(6000):
        frame = bytearray(encode(rng.randrange(0, 65536), rng.choice(["PING", "SET", "SETALL", "ESTOP", "HELLO"]),
                                 *[str(rng.randrange(-5, 400000)) for _ in range(rng.randrange(0, 4))]))
        r = rng.random()
        if r < 0.15:
            frame[rng.randrange(len(frame))] = rng.randrange(256)
        elif r < 0.25:
            frame = frame[:rng.randrange(1, len(frame))]
        elif r < 0.3:
            frame = frame[:-1]
        elif r < 0.35:
            frame = bytearray(b"$%d %s  now\n" % (rng.randrange(1, 99), rng.choice([b"estop", b"ESTOP", b"PING"])))
        elif r < 0.4:
            frame = bytearray(rng.choice(b"$*\r\n 0123456789ABCDEF") if rng.random() < 0.5 else rng.randrange(256)
                              for _ in range(rng.randrange(1, 40)))
        elif r < 0.42:
            frame = bytearray(b"$1 X " + b"A" * rng.randrange(500, 520) + b"\n")
        elif r < 0.45:
            frame = frame.replace(b"\n", b"\r\n")
        out.append(bytes(frame))
    return b"".join(out)


def test_decoder_matches_the_python_decoder_event_for_event(tmp_path):
    """The C decoder and tenslab.drivers.codec, fed one byte at a time (a UART's way), give the
    same frames and the same rejection reasons in the same order."""
    subprocess.run(["make", "-C", str(fwbuild.firmware_dir()), "decoder", f"BUILD={tmp_path}"], check=True,
                   capture_output=True)
    data = _stream(random.Random(7))
    decoder, python = Decoder(allow_unchecked=True), []
    for i in range(len(data)):
        for item in decoder.feed(data[i:i + 1]):
            python.append(f"OK {item.id} {item.verb} {len(item.args)} {int(item.checked)}"
                          if isinstance(item, Frame) else f"BAD {item.reason}")
    proc = subprocess.run([str(tmp_path / "decode_stdin")], input=data, capture_output=True, timeout=60)
    assert proc.returncode == 0 and not SANITIZER_REPORT.search(proc.stderr.decode()), proc.stderr
    c = proc.stdout.decode().splitlines()
    reasons = {line for line in python if line.startswith("BAD")}
    assert {"BAD crc", "BAD too-long", "BAD garbage", "BAD interrupted", "BAD charset", "BAD checksum-format",
            "BAD syntax"} <= reasons
    assert len(python) > 5000 and c == python


def test_driver_handshake_motion_and_readings(firmware):
    fw = firmware()
    with connect(fw.port, "six-rod", timeout=0.5) as driver:
        hs = driver.handshake
        assert (hs.robot, hs.n_channels, hs.protocol, hs.watchdog_s, hs.imu) == ("six-rod", 24, 1, 1.0, True)
        assert driver.link.hello["rev"] == "2" and driver.link.hello["sn"] == "SIM-six-rod-0000"
        assert [ch.edge for ch in hs.channels[:3]] == ["1-5", "1-6", "1-9"]
        assert driver.status().latches == ()  # the fresh boot's RESET acknowledged by the driver
        targets = [300000] * 24
        targets[3], targets[7] = 280000, 290000
        assert driver.link.request("SETALL", *targets).frame.verb == "OK"
        time.sleep(1.5)  # 20 mm at 20 mm/s and the approach
        pos = [int(v) for v in driver.link.request("POS").values]
        assert abs(pos[3] - 280000) <= 50 and abs(pos[7] - 290000) <= 50 and pos[0] == 300000
        lengths = [int(v) for v in driver.link.request("LEN").values]
        assert lengths == pos  # the stand-in plant: each edge is its actuator
        with pytest.raises(FirmwareError) as refused:
            driver.link.request("SET", 3, 350000)
        assert refused.value.code == 4 and "max=300000" in refused.value.detail
    fw.stop()


def _requests(rng, n_channels, rev2):
    """Requests whose replies carry no reading: they must be the same bytes from both firmwares."""
    def value():
        return rng.choice([str(rng.randrange(190000, 310000)), str(rng.randrange(-3, n_channels + 3)), "x1", "-0",
                           "1234567890", str(rng.randrange(0, 70000))])
    for i in range(400):
        verb = rng.choice(["CHAN", "SET", "SET", "SETALL", "HOLD", "PING", "ESTOP", "CLEAR", "TELEM", "FROB", "BYE"])
        if verb == "SETALL":
            args = [str(rng.randrange(198000, 302000)) for _ in range(n_channels + rng.choice([0, 0, 0, -1, 1]))]
        elif verb == "CLEAR":  # the conditional CLEAR only against a revision-2 Python firmware
            args = rng.choice([["ESTOP", "0"], ["ESTOP,RESET", "1"], ["WDOG", "x"], ["FOO", "0"], ["RESET"]]) \
                if rev2 and rng.random() < 0.5 else []
        else:
            args = [value() for _ in range(rng.choice([0, 1, 1, 2, 2, 3]))]
        if verb == "TELEM" and args:
            args = args[:1] if rng.random() < 0.7 else args  # keep telemetry mostly off: TEL is timed
            if args == ["0"] or rng.random() < 0.9:
                args = [rng.choice(["0", "10", "60001", "-5", "x"])] + args[1:]
        yield 1 + i, verb, args


@pytest.fixture
def memory_dir():
    """A folder on tmpfs where there is one (else the usual temporary folder), removed after the test."""
    shm = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
    with tempfile.TemporaryDirectory(dir=shm) as folder:
        yield folder


def test_replies_are_the_python_firmwares_byte_for_byte(firmware, memory_dir):
    """The same requests to the Python firmware (tenslab.sim) and the native one: every reply
    that carries no reading (CHAN of every channel, motion, refusals, errors, latches) is the
    same frame, byte for byte."""
    from tenslab.robots import load_robot
    from tenslab.sim.config import SimConfig
    from tenslab.sim.firmware import Firmware as PythonFirmware

    python = PythonFirmware(load_robot("six-rod"), SimConfig(seed=0))
    # its state file in memory where there is a tmpfs: every ESTOP and CLEAR of ESTOP fsyncs it
    # before the reply, and ~70 fsyncs on a busy disk made this test take half a minute
    fw = firmware(state=os.path.join(memory_dir, "state"))
    wire = Wire(fw.port)
    compared = 0

    def both(frame_id, verb, *args):
        data = encode(frame_id, verb, *args)
        theirs = [f for f in python.feed(data, 0.0) if f.startswith(b"$%d " % frame_id)]
        wire.serial.write(data)
        ours, mine = b"", []
        end = time.monotonic() + 1.0
        while not mine and time.monotonic() < end:
            ours += wire.serial.read(wire.serial.in_waiting or 1)
            mine = [line + b"\n" for line in ours.split(b"\n") if line.startswith(b"$%d " % frame_id)]
        assert mine == theirs, (verb, args)
        return mine

    for ch in range(24):  # one channel table
        assert both(1000 + ch, "CHAN", ch)[0].startswith(b"$%d OK ch=%d kind=lin unit=um min=200000 " % (1000 + ch, ch))
    rev2 = b" rev=2 " in python.feed(encode(999, "HELLO"), 0.0)[0]
    for frame_id, verb, args in _requests(random.Random(3), 24, rev2):
        both(frame_id, verb, *args)
        compared += 1
    assert compared == 400
    wire.close()
    fw.stop()


def test_estop_conditional_clear_and_stale(firmware):
    fw = firmware()
    with connect(fw.port, "six-rod", timeout=0.5) as driver:
        link = driver.link
        link.request("ESTOP")
        status = driver.status()
        assert status.latches == ("ESTOP",) and link.request("STAT").fields["estops"] == "1"
        with pytest.raises(FirmwareError) as refused:
            link.request("SET", 0, 250000)
        assert refused.value.code == 6
        with pytest.raises(FirmwareError) as stale:  # a stop the host did not see: never cleared
            link.request("CLEAR", "ESTOP", "0")
        assert stale.value.code == 12 and stale.value.name == "STALE" and "estops=1 latch=ESTOP" in stale.value.detail
        with pytest.raises(FirmwareError) as syntax:
            link.request("CLEAR", "ESTOP,BRAKE", "1")
        assert syntax.value.code == 2
        assert link.request("CLEAR", "ESTOP", "1").fields["latch"] == "-"
        assert link.request("SET", 0, 250000).frame.verb == "OK"
    fw.stop()


def test_estop_latch_and_count_survive_a_restart(firmware):
    fw = firmware()
    wire = Wire(fw.port)
    assert wire.request(1, "ESTOP").verb == "OK"
    wire.close()
    fw.stop()
    fw = firmware()
    wire = Wire(fw.port)
    assert fields(wire.request(1, "HELLO"))["boot"] == "2"
    stat = fields(wire.request(2, "STAT"))
    assert (stat["latch"], stat["estops"], stat["boot"]) == ("ESTOP,RESET", "1", "2")
    wire.close()
    fw.stop()


@pytest.mark.parametrize("damage", ["check", "garbage"])
def test_a_damaged_state_file_latches_estop(firmware, tmp_path, damage):
    state = tmp_path / "state"
    state.write_text("tenslab-fw-state magic=54534c31 boot=7 estops=3 estop=0 check=1\n" if damage == "check"
                     else "\x00\x13 half a write")
    fw = firmware(state=state)
    wire = Wire(fw.port)
    stat = fields(wire.request(1, "STAT"))
    assert (stat["latch"], stat["boot"], stat["estops"]) == ("ESTOP,RESET", "1", "0")
    wire.close()
    err = fw.stop()
    assert ("is damaged: ESTOP latched to be safe" in err) == (damage == "garbage")
    assert "estop=1" in state.read_text()


def test_watchdog_trips_after_one_second_of_silence_and_bye_disarms(firmware):
    fw = firmware()
    wire = Wire(fw.port)
    assert wire.request(1, "CLEAR").verb == "OK"
    started = time.monotonic()
    event = wire.wait_unsolicited("WDOG", 3.0)
    quiet = time.monotonic() - started
    assert 0.95 < quiet < 1.3
    assert 1000 <= int(fields(event)["quiet"]) <= 1010 and fields(event)["action"] == "hold"
    assert fields(wire.request(2, "STAT"))["latch"] == "WDOG"
    wire.request(3, "CLEAR")
    assert wire.request(4, "BYE").verb == "OK"
    assert not [f for f in wire.frames(1.5) if f.args[:1] == ("WDOG",)]
    assert fields(wire.request(5, "STAT"))["latch"] == "-"
    wire.close()
    fw.stop()


def test_watchdog_release_pays_the_spools_out(firmware):
    fw = firmware(using=fwbuild.build("twelve-rod", watchdog_action="release", watchdog_ms=300, sanitize=True))
    wire = Wire(fw.port)
    hello = fields(wire.request(1, "HELLO"))
    assert (hello["ch"], hello["wd"], hello["wdmode"]) == ("48", "300", "release")
    wire.request(2, "CLEAR")
    before = [int(v) for v in values(wire.request(3, "POS"))]
    event = wire.wait_unsolicited("WDOG", 2.0)
    assert fields(event)["action"] == "release"
    time.sleep(0.5)
    after = [int(v) for v in values(wire.request(4, "POS"))]
    assert all(a > b + 300 for a, b in zip(after, before))  # 1304 counts/s unpowered, towards max=5215
    wire.close()
    fw.stop()


def test_damaged_frames_get_badframe_and_a_typed_estop_stops(firmware):
    fw = firmware()
    wire = Wire(fw.port)
    wire.serial.write(b"$1 PING*0000\n")
    bad = wire.wait_unsolicited("ER", 1.0)
    assert bad.id == 0 and bad.args[:3] == ("1", "BADFRAME", "crc")
    wire.serial.write(b"$2 PING\n")  # only ESTOP works without a checksum
    assert wire.wait_unsolicited("ER", 1.0).args[:3] == ("1", "BADFRAME", "no-checksum")
    wire.serial.write(b"$3 estop now\n")
    typed = [f for f in wire.frames(0.5) if f.id == 3][0]
    assert (typed.verb, typed.args) == ("OK", ("ignored=1",))
    stat = fields(wire.request(4, "STAT"))
    assert stat["bad"] == "2" and stat["estops"] == "1" and stat["latch"] == "ESTOP,RESET"
    wire.close()
    fw.stop()


def test_a_jammed_channel_stalls_into_fault(firmware):
    fw = firmware("--jam", "4")  # channel 2 makes no progress
    wire = Wire(fw.port)
    wire.request(1, "CLEAR")
    assert wire.request(2, "SET", 2, 250000).verb == "OK"
    started = time.monotonic()
    event = wire.wait_unsolicited("STALL", 2.0)
    assert time.monotonic() - started < 0.5
    assert (fields(event)["ch"], fields(event)["flt"]) == ("2", "4")
    stat = fields(wire.request(3, "STAT"))
    assert (stat["st"], stat["flt"]) == ("FAULT", "4")
    wire.close()
    fw.stop()


DAMAGED_REPLIES = ["ER plant hiccup", "OK len=1,2 cur=3 jam=0", "OK len=" + ",".join(["99999999999"] * 24) + " cur=" +
              ",".join(["1"] * 24) + " jam=0", "OK cur=1 jam=zz", "", "OK len=" + "-," * 23 + "- cur=" + "1," * 23 +
              "1 jam=0 gnd=1"]


class StubPlant:
    """A plant-link server of SPEC's plant link v1 in a thread, for the firmware's client side:
    it records each request and answers SENSE with lengths of 1000 um more than each position,
    currents 100+i mA, the `jam` mask it is told, an IMU and ground contacts."""

    def __init__(self, path, n, damage_every=0):
        self.n, self.jam, self.lines, self.damage_every, self.senses = n, 0, [], damage_every, 0
        self.server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.server.bind(str(path))
        self.server.listen(1)
        self.path = str(path)
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        try:
            self._answer()
        except (BrokenPipeError, ConnectionResetError):  # the firmware ended without BYE (a test killed it)
            pass

    def _answer(self):
        client, _ = self.server.accept()
        with client, client.makefile("rwb") as f:
            for raw in f:
                line = raw.decode().rstrip("\n")
                self.lines.append((time.monotonic(), line))
                words = line.split(" ")
                if words[0] == "SENSE":
                    self.senses += 1
                if words[0] == "HELLO":
                    reply = f"OK {words[1]} {words[2]} imu=1 gnd=1"
                elif words[0] == "SENSE" and self.damage_every and self.senses % self.damage_every == 0:
                    reply = DAMAGED_REPLIES[self.senses // self.damage_every % len(DAMAGED_REPLIES)]
                elif words[0] == "SENSE":
                    pos = [int(w) for w in words[3:]]
                    reply = (f"OK len={','.join(str(p + 1000) for p in pos)} "
                             f"cur={','.join(str(100 + i) for i in range(self.n))} jam={self.jam:x} "
                             "imu=1000000,0,0,0,1,2,9810 gnd=482 gndh=3:142,502,482")
                else:
                    reply = "OK"
                f.write(reply.encode() + b"\n")
                f.flush()
                if words[0] == "BYE":
                    return


def test_plant_link_client_senses_every_20_ms_and_uses_the_plant(firmware, tmp_path):
    plant = StubPlant(tmp_path / "plant.sock", 24)
    fw = firmware("--plant", plant.path)
    wire = Wire(fw.port)
    assert fields(wire.request(1, "HELLO"))["ch"] == "24"
    assert plant.lines[0][1] == "HELLO robot=six-rod ch=24"
    wire.request(2, "CLEAR")
    assert wire.request(3, "SET", 5, 250000).verb == "OK"
    time.sleep(0.3)
    pos, lengths = values(wire.request(4, "POS")), values(wire.request(5, "LEN"))
    assert abs(int(lengths[5]) - int(pos[5]) - 1000) <= 400  # the plant's answer to a SENSE of <= 20 ms ago
    assert int(pos[5]) < 300000 - 4000  # moving at 20 mm/s
    assert values(wire.request(6, "CUR"))[:3] == ("100", "101", "102")
    assert values(wire.request(7, "IMU")) == ("1000000", "0", "0", "0", "1", "2", "9810")
    stat = fields(wire.request(8, "STAT"))
    assert (stat["gnd"], stat["gndh"]) == ("482", "3:142,502,482")
    senses = [(t, line.split(" ")) for t, line in plant.lines if line.startswith("SENSE")]
    gaps = [b[0] - a[0] for a, b in zip(senses, senses[1:])]
    assert len(senses) > 20 and max(gaps) < 0.020
    moving = [words for _, words in senses if words[2] == "20"]  # channel 5 in the driven mask
    assert moving and all(len(words) == 3 + 24 for words in moving)
    plant.jam = 1 << 5  # the plant jams channel 5: no progress, stall detected
    wire.request(9, "SET", 5, 200000)
    event = wire.wait_unsolicited("STALL", 2.0)
    assert (fields(event)["ch"], fields(event)["flt"]) == ("5", "20")
    wire.close()
    fw.stop()
    plant.thread.join(2)
    assert plant.lines[-1][1] == "BYE"


def test_malformed_plant_replies_are_skipped(firmware, tmp_path):
    plant = StubPlant(tmp_path / "plant.sock", 24, damage_every=3)
    fw = firmware("--plant", plant.path)
    wire = Wire(fw.port)
    wire.request(1, "CLEAR")
    for i in range(20):  # a third of the replies damaged: every reading is still a good one
        pos, lengths = values(wire.request(2 + 2 * i, "POS")), values(wire.request(3 + 2 * i, "LEN"))
        assert all(abs(int(ln) - int(p) - 1000) <= 400 for ln, p in zip(lengths, pos))
        time.sleep(0.02)
    assert plant.senses > 30
    wire.close()
    assert fw.stop().count("malformed SENSE reply") == 1  # said once, not per reply


def test_header_refuses_bad_options_in_one_line():
    with pytest.raises(TenslabError, match=r"watchdog_ms=0: an integer in 1\.\.600000"):
        header("six-rod", watchdog_ms=0)
    with pytest.raises(TenslabError, match="serial 'a b'"):
        header("six-rod", serial="a b")
    text = header("twelve-rod", seed=3)
    assert "#define FW_NCH 48" in text and '"SIM-twelve-rod-0003"' in text and ".kind = FW_SPOOL" in text


def test_build_is_cached_by_header(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = fwbuild.build("six-rod", watchdog_ms=500)
    made = first.stat().st_mtime_ns
    assert first.parent.parent == tmp_path / "tenslab" / "firmware" and first.parent.name.startswith("native-")
    assert fwbuild.build("six-rod", watchdog_ms=500) == first and first.stat().st_mtime_ns == made
    assert fwbuild.build("six-rod", watchdog_ms=600) != first
    monkeypatch.setenv("PATH", str(tmp_path / "nowhere"))
    with pytest.raises(TenslabError, match="needs make on PATH"):
        fwbuild.build("six-rod", watchdog_ms=500)
    assert os.access(first, os.X_OK)
