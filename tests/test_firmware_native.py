"""The C reference firmware (firmware/): its unit tests and parser soak under ASan+UBSan, and
its native build behind a real pty, spoken to by tenslab's own driver over pyserial with the
stand-in plant (each edge's length is its actuator's). The native binary under test is the
sanitized one: every test ends by stopping it with SIGTERM and checking that it exited 0
with no sanitizer report."""

import os
import re
import signal
import subprocess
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

    def start(*args):
        fw = Firmware(binary, "--state", tmp_path / "state", *args)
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
            data = self.serial.read(4096)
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
