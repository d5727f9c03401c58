"""docs/protocol.md stays true: its example frames are valid, and the simulated firmware
answers the doc's requests byte for byte as the doc shows (where the answer is determined)."""

import re
from pathlib import Path

import pytest

from tenslab.drivers.codec import decode, encode
from tenslab.robots import load_robot
from tenslab.sim import Firmware, SimConfig

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
FRAME_LINE = re.compile(r"^    (\$[0-9]+ .*)$")  # indented example frames, not the templates


def doc_frames() -> list[bytes]:
    return [m.group(1).encode() for line in DOC.read_text().splitlines() if (m := FRAME_LINE.match(line))]


def test_the_doc_has_examples():
    assert len(doc_frames()) >= 30


@pytest.mark.parametrize("line", doc_frames(), ids=lambda b: b.decode()[:40])
def test_every_example_frame_is_valid(line):
    if b"*" not in line:
        pytest.skip("a frame typed without checksum (the ESTOP example)")
    frame = decode(line)
    assert encode(frame.id, frame.verb, *frame.args).rstrip(b"\n") == line.replace(line[-4:], line[-4:].upper())


def _reply(robot_name: str, *requests: bytes) -> list[bytes]:
    """The firmware's replies to the doc's requests, in order (clock fixed at t = 5 s)."""
    firmware = Firmware(load_robot(robot_name), SimConfig(seed=1), t=0.0)
    return [b"".join(firmware.feed(r + b"\n", 5.0)).rstrip(b"\n") for r in requests]


def _doc_reply_to(request: bytes) -> bytes:
    frames = doc_frames()
    return frames[frames.index(request) + 1]


@pytest.mark.parametrize("request_line", [b"$1 HELLO*7DF0", b"$2 CHAN 0*0F36", b"$6 SET 3 250000*ABEC",
                                          b"$7 SET 3 350000*952D", b"$15 HOLD*EE39", b"$11 PING*925D",
                                          b"$14 TELEM 100*074E", b"$17 IMU*CAB4"])
def test_six_rod_firmware_answers_as_the_doc_says(request_line):
    # the boot's RESET latch is acknowledged first, as a host does when it starts a session
    assert _reply("six-rod", b"$5 CLEAR*88EF", request_line)[1] == _doc_reply_to(request_line)


def test_twelve_rod_channel_is_as_the_doc_says():
    assert _reply("twelve-rod", b"$3 CHAN 0*48E5")[0] == _doc_reply_to(b"$3 CHAN 0*48E5")


def test_estop_refusal_and_status_are_as_the_doc_says():
    got = _reply("six-rod", b"$4 STAT*67EC", b"$5 CLEAR*88EF", b"$12 ESTOP*2586", b"$13 SET 3 250000*B7E3")
    assert got[1:] == [_doc_reply_to(b"$5 CLEAR*88EF"), _doc_reply_to(b"$12 ESTOP*2586"),
                       _doc_reply_to(b"$13 SET 3 250000*B7E3")]
    status = decode(got[0])
    assert status.args[1:] == decode(_doc_reply_to(b"$4 STAT*67EC")).args[1:]  # all but the time


def test_estop_typed_without_checksum_works():
    firmware = Firmware(load_robot("six-rod"), SimConfig(), t=0.0)
    assert firmware.feed(b"$1 ESTOP\r", 1.0) == [encode(1, "OK")]
    assert "ESTOP" in firmware.latches
    out = firmware.feed(b"$2 PING\r", 1.0)  # any other command needs its checksum
    assert out == [encode(0, "ER", 1, "BADFRAME", "no-checksum")]


def test_the_stance_history_example_reads_as_the_doc_says():
    """STAT gndh=: the doc's roll (2,7,9) -> (2,9,11) -> (2,8,11) is what the host's decoder reads."""
    from tenslab.drivers.protocol import split_fields
    from tenslab.drivers.robot import Status
    six = load_robot("six-rod")
    (line,) = [f for f in doc_frames() if b"gndh=" in f]
    _values, fields = split_fields(decode(line).args)
    status = Status.from_fields(fields, six.n_edges)
    count, stances = status.stances
    assert count == 3 and [[six.label(n) for n in s] for s in stances] == [[2, 7, 9], [2, 9, 11], [2, 8, 11]]
    assert [six.label(n) for n in status.ground] == [2, 8, 11]
    assert Status.from_fields(fields | {"gndh": "0:-"}, six.n_edges).stances == (0, ())


def test_the_revision_2_examples_are_what_the_firmware_answers():
    """The conditional CLEAR's example block, request by request, from a fresh boot (RESET, count 0)."""
    frames = doc_frames()
    start = frames.index(b"$30 CLEAR RESET 0*AE0A")
    block = frames[start:start + 12]
    requests, replies = block[0::2], block[1::2]
    assert _reply("six-rod", *requests) == replies
