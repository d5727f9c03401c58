"""The frame codec: byte-exact frames, and fuzzing with hypothesis (it never crashes on any
bytes and never returns a frame whose checksum is wrong)."""

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from tenslab.drivers import protocol
from tenslab.drivers.codec import BadFrame, Decoder, Frame, FrameError, crc16, decode, encode, split


def crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit, as a reference independent of the codec."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value():
    assert crc16(b"123456789") == 0x29B1 == crc16_bitwise(b"123456789")


@given(st.binary(max_size=600))
def test_crc_matches_bitwise_reference(data):
    assert crc16(data) == crc16_bitwise(data)


def test_encode_is_byte_exact():
    assert encode(6, "SET", 3, 250000) == b"$6 SET 3 250000*ABEC\n"
    assert encode(1, "HELLO") == b"$1 HELLO*7DF0\n"
    assert encode(0, "ER", 1, "BADFRAME", "crc") == b"$0 ER 1 BADFRAME crc*2FB9\n"


def test_decode_is_byte_exact():
    assert decode(b"$6 SET 3 250000*ABEC") == Frame(6, "SET", ("3", "250000"))
    assert decode(b"$6 SET 3 250000*abec") == Frame(6, "SET", ("3", "250000"))  # either hex case


@pytest.mark.parametrize("line, reason", [
    (b"$6 SET 3 250000*ABED", "crc"),
    (b"$6 SET 3 250000", "no-checksum"),
    (b"$6 SET 3 250000*AB", "checksum-format"),
    (b"$6  SET 3 250000*" + f"{crc16(b'6  SET 3 250000'):04X}".encode(), "syntax"),  # double space
    (b"$06 SET*" + f"{crc16(b'06 SET'):04X}".encode(), "syntax"),  # leading zero in the id
    (b"$70000 SET*" + f"{crc16(b'70000 SET'):04X}".encode(), "syntax"),  # id beyond 65535
    (b"$6 set*" + f"{crc16(b'6 set'):04X}".encode(), "syntax"),  # verbs are capitals
    (b"$6 SET \xff*0000", "charset"),
    (b"$6 " + b"9" * 520 + b"*0000", "too-long"),
])
def test_decode_rejects(line, reason):
    with pytest.raises(FrameError) as info:
        decode(line)
    assert info.value.reason == reason


def test_unchecked_frames_only_when_allowed():
    assert decode(b"$1 estop", allow_unchecked=True) == Frame(1, "ESTOP", (), checked=False)
    with pytest.raises(FrameError):
        decode(b"$1 ESTOP")


@pytest.mark.parametrize("args", [("a b",), ("",), ("x*y",), ("$",), ("é",), ("€",)])
def test_encode_refuses_unsendable_arguments(args):
    with pytest.raises(ValueError):
        encode(1, "SET", *args)


def test_encode_refuses_overlong_frames():
    with pytest.raises(ValueError):
        encode(1, "SETALL", *([300000] * 80))
    assert len(encode(65535, "OK", "t=4294967295", *([-300000] * protocol.MAX_CHANNELS))) <= protocol.MAX_FRAME


def test_split_resynchronises_after_garbage_and_broken_frames():
    stream = (b"noise\xff\x00" + encode(1, "PING") + b"$2 SET 1 2*0000\n"  # bad checksum
              + b"$3 PI" + encode(4, "STAT") + b"\r\n\r\n" + encode(5, "POS") + b"$6 HEL")
    items, tail, garbage = split(stream)
    frames = [i for i in items if isinstance(i, Frame)]
    bad = [i for i in items if isinstance(i, BadFrame)]
    assert [f.id for f in frames] == [1, 4, 5]
    assert [b.reason for b in bad] == ["garbage", "crc", "interrupted"]
    assert tail == b"$6 HEL"
    assert garbage == len(b"noise\xff\x00")


# -- fuzzing -----------------------------------------------------------------------
_arg = st.text(alphabet=st.characters(min_codepoint=0x21, max_codepoint=0x7E, exclude_characters="$*"),
               min_size=1, max_size=12)
_verb = st.from_regex(r"[A-Z][A-Z0-9]{0,7}", fullmatch=True)
frames = st.builds(lambda i, v, a: Frame(i, v, tuple(a)), st.integers(0, protocol.MAX_ID), _verb,
                   st.lists(_arg, max_size=8))


def _verbatim_with_valid_crc(frame: Frame, data: bytes) -> bool:
    """Does `frame` stand in `data` as "$<body>*<hex>" with the right CRC of that body?"""
    body = str(frame).encode()
    start = data.find(b"$" + body + b"*")
    while start >= 0:
        crc = data[start + len(body) + 2:start + len(body) + 6]
        if len(crc) == 4 and int(crc, 16) == crc16(body):
            return True
        start = data.find(b"$" + body + b"*", start + 1)
    return False


@settings(max_examples=400)
@given(st.binary(max_size=2000))
def test_split_never_crashes_and_never_invents_a_frame(data):
    items, tail, garbage = split(data)
    assert data.endswith(tail) and len(tail) < protocol.MAX_FRAME
    assert garbage >= 0
    for item in items:
        assert isinstance(item, (Frame, BadFrame))
        if isinstance(item, Frame):
            assert item.checked and _verbatim_with_valid_crc(item, data)


@settings(max_examples=300)
@given(st.lists(st.one_of(frames.map(lambda f: encode(f.id, f.verb, *f.args)), st.binary(max_size=40)),
                max_size=12))
def test_frames_mixed_with_any_bytes_decode_only_to_what_was_sent(pieces):
    data = b"".join(pieces)
    for item in split(data)[0]:
        if isinstance(item, Frame):
            assert _verbatim_with_valid_crc(item, data)


@settings(max_examples=300)
@given(st.lists(frames, min_size=1, max_size=10), st.data())
def test_any_chunking_gives_the_frames_sent(sent, data):
    stream = b"".join(encode(f.id, f.verb, *f.args) for f in sent)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder, got = Decoder(), []
    for a, b in zip([0, *cuts], [*cuts, len(stream)]):
        got += decoder.feed(stream[a:b])
    assert got == sent
    assert decoder.tail == b"" and decoder.bad_frames == 0


@settings(max_examples=400)
@given(st.lists(frames, min_size=1, max_size=4), st.data())
def test_a_corrupted_byte_never_yields_a_frame_that_was_not_sent(sent, data):
    stream = bytearray(b"".join(encode(f.id, f.verb, *f.args) for f in sent))
    at = data.draw(st.integers(0, len(stream) - 1))
    flip = data.draw(st.integers(1, 255))
    assume(stream[at] ^ flip not in b"$\r\n")  # a byte turned into framing cuts frames: the test above
    stream[at] ^= flip
    for item in split(bytes(stream))[0]:
        if isinstance(item, Frame):
            assert item in sent  # CRC-16 catches every error within 16 bits


def test_garbage_arriving_in_pieces_is_one_damaged_line():
    """A frame whose "$" was damaged arrives byte by byte over a socket: one report, not one a byte."""
    decoder, items = Decoder(), []
    for byte in b"#5 OK t=1 2 3*ABCD\n":
        items += decoder.feed(bytes([byte]))
    assert items == [BadFrame("garbage", b"#5 OK t=1 2 3*ABCD")]
    assert decoder.feed(encode(6, "OK")) == [Frame(6, "OK")]


def test_a_frame_whose_end_of_line_was_damaged_is_rejected_without_waiting():
    items, tail, _ = split(encode(6, "OK").replace(b"\n", b"\x0b"))
    assert [type(i) for i in items] == [BadFrame] and tail == b""
