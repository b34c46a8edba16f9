"""The command-link protocol: COBS framing and CRC against independent references, round
trips, exact error messages, the frame splitter on damaged streams, the register map and
its range checks, the session header ARM builds, and the generated docs."""

import itertools
import math
import random
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from odoscope.host import format as F  # noqa: N812
from odoscope.host import protocol as P  # noqa: N812

FAST = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: Damage tests run on fixed examples: a CRC-16 collision (about 2**-16 per damaged
#: frame) would then fail every run, not one run in a few hundred.
FIXED = settings(max_examples=300, deadline=None, derandomize=True, database=None,
                 suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- references


def ref_cobs_encode(data: bytes) -> bytes:
    """COBS written from the paper: a code byte n is followed by n - 1 non-zero bytes and
    stands for a zero after them unless n is 0xFF; like the PyPI package, a full block of
    254 bytes at the very end is not followed by an empty block."""
    out, block = bytearray(), bytearray()
    for i, b in enumerate(data):
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
                if i == len(data) - 1:
                    return bytes(out)
    return bytes(out + bytes([len(block) + 1]) + block)


def ref_crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit: poly 0x1021, init 0xFFFF, MSB first, no xorout."""
    crc = 0xFFFF
    for byte in data:
        for bit in range(7, -1, -1):
            feedback = (crc >> 15) ^ (byte >> bit & 1)
            crc = (crc << 1) & 0xFFFF
            if feedback:
                crc ^= 0x1021
    return crc


def ref_wire(content: bytes) -> bytes:
    return ref_cobs_encode(content + ref_crc16(content).to_bytes(2, "little")) + b"\x00"


LISTED_BODIES = [
    b"", b"\x00", b"\x00\x00", b"\x01", b"\x11\x22\x00\x33", b"\x11\x00\x00\x00",
    bytes(range(1, 254)), bytes(range(1, 255)), bytes(range(1, 256)), bytes(range(256)),
    b"\x01" * 254, b"\x01" * 254 + b"\x00", b"\x01" * 255, b"\x01" * 508, b"\x01" * 509,
    b"\x00" * 300, b"\xff" * 2121, bytes(range(256)) * 9,
]


@pytest.mark.parametrize("body", LISTED_BODIES, ids=lambda b: f"{len(b)}B")
def test_reference_cobs_matches_the_cobs_package_on_listed_bodies(body):
    assert ref_cobs_encode(body) == cobs.encode(body)
    assert cobs.decode(ref_cobs_encode(body)) == body
    assert len(cobs.encode(body)) <= P.cobs_max_encoded(len(body))


@FAST
@given(st.binary(max_size=700))
def test_reference_cobs_matches_the_cobs_package(body):
    assert ref_cobs_encode(body) == cobs.encode(body)
    assert 0 not in cobs.encode(body)


@pytest.mark.parametrize("n", [0, 1, 2, 253, 254, 255, 256, 507, 508, 509, 2121])
def test_cobs_max_encoded_is_the_worst_case(n):
    worst = len(cobs.encode(b"\x01" * n))  # no zeros: one code byte per 254 bytes
    assert P.cobs_max_encoded(n) == worst
    assert all(len(cobs.encode(bytes(random.Random(n + k).choices(range(256), k=n))))
               <= worst for k in range(20))


def test_crc16_check_value_and_bitwise_reference():
    assert P.crc16(b"123456789") == 0x29B1 == ref_crc16(b"123456789")
    assert P.crc16(b"") == 0xFFFF


@FAST
@given(st.binary(max_size=300))
def test_crc16_equals_the_bitwise_reference(data):
    assert P.crc16(data) == ref_crc16(data)


@FAST
@given(st.sampled_from(list(P.Command)), st.integers(0, 255), st.binary(max_size=252))
def test_request_frames_are_cobs_of_content_and_crc(command, tag, args):
    wire = P.encode_request(command, tag, args)
    assert wire == ref_wire(bytes([command, tag]) + args)
    assert wire.count(0) == 1 and wire[-1] == 0
    assert P.decode_frame(wire[:-1], max_body=P.MAX_REQUEST_BODY) == bytes([command, tag]) + args


@FAST
@given(st.sampled_from([*P.Command, P.NO_COMMAND]), st.integers(0, 255),
       st.sampled_from(list(P.Status)), st.binary(max_size=P.MAX_REPLY_DATA))
def test_replies_round_trip(command, tag, status, data):
    wire = P.encode_reply(command, tag, status, data)
    assert wire == ref_wire(bytes([command | 0x80, tag, status]) + data)
    assert len(wire) - 1 <= P.MAX_REPLY_FRAME
    reply = P.parse_reply(P.decode_frame(wire[:-1]))
    assert reply == P.Reply(command, tag, status, data)
    assert reply.encode() == wire


def test_no_command_reply_byte_is_ff_and_every_command_has_its_reply_byte():
    assert P.encode_reply(P.NO_COMMAND, 0, P.Status.BAD_CRC) == ref_wire(b"\xff\x00\x01")
    assert P.encode_reply(P.Command.ARM, 9, P.Status.OK) == ref_wire(b"\x84\x09\x00")
    assert [int(c) for c in P.Command] == [1, 2, 3, 4, 5, 6, 7, 8]


def test_constants_of_the_specification():
    assert P.IDENTITY_MAGIC == 0x4C4F444F and P.ERASE_TOKEN == 0x45504957
    assert P.PROTOCOL_VERSION == 1 and P.REPLY_FLAG == 0x80 and P.NO_COMMAND == 0xFF
    assert P.MAX_REQUEST_BODY == 256 and P.MAX_WRITES == 50 and P.MAX_READ_PAGES == 2**24
    assert P.MAX_REQUEST_FRAME == 258 and P.MAX_REPLY_BODY == 3 + 4 + 2112 + 2
    assert {s.name: s.value for s in P.Status} == {
        "OK": 0, "BAD_CRC": 1, "BAD_FRAME": 2, "TOO_LONG": 3, "UNKNOWN_COMMAND": 4,
        "BAD_LENGTH": 5, "BAD_REGISTER": 6, "OUT_OF_RANGE": 7, "BUSY": 8, "NOT_LOGGING": 9,
        "NOT_READY": 10, "FLASH_FULL": 11, "BAD_TOKEN": 12, "BAD_ADDRESS": 13,
        "FLASH_ERROR": 14}
    assert [(s.name, s.value) for s in P.State] == [
        ("STARTING", 0), ("IDLE", 1), ("LOGGING", 2), ("FINISHING", 3), ("ERASING", 4),
        ("FAILED", 5)]
    assert [(f.name, f.value) for f in P.StatusFlag] == [
        ("FLASH_FULL", 1), ("SESSION_FLASH_FULL", 2), ("IMU_CONFIGURED", 4),
        ("IMU_NO_ANSWER", 8), ("IMU_STALE", 16), ("QEP_ERROR", 32), ("HEADER_WRITTEN", 64)]
    assert P.uart_line_bytes_per_s(115200) == 11520


# --------------------------------------------------------------------------- layouts


IDENTITY_FIELDS = [
    ("magic", "u32"), ("protocol_version", "u16"), ("format_version", "u16"),
    ("firmware_id", "u32"), ("clock_hz", "u32"), ("n_odometers", "u8"), ("nand_ready", "u8"),
    ("timing_mode", "u8"), ("manufacturer_id", "u8"), ("device_id", "u8"), ("reserved", "u8"),
    ("page_size", "u16"), ("spare_size", "u16"), ("pages_per_block", "u16"),
    ("blocks", "u32"), ("link_baud", "u32"), ("imu_baud", "u32")]
STATUS_FIELDS = [
    ("state", "u8"), ("flags", "u8"), ("reserved", "u16"), ("session_id", "u32"),
    ("samples", "u32"), ("records", "u32"), ("overflows", "u32"), ("lost_records", "u32"),
    ("data_pages", "u32"), ("pages_written", "u32"), ("append_row", "u32"),
    ("bad_blocks", "u16"), ("program_failures", "u16"), ("erase_failures", "u16"),
    ("imu_oversized", "u16"), ("corrected_bits", "u32"), ("uncorrectable_sectors", "u32"),
    ("qep_errors", "u32"), ("imu_messages", "u32"), ("imu_bad_checksum", "u16"),
    ("imu_framing_errors", "u16"), ("imu_overruns", "u16"), ("imu_unknown", "u16"),
    ("imu_truncated", "u16"), ("link_errors", "u16"), ("link_framing_errors", "u16"),
    ("link_overruns", "u16")]


@pytest.mark.parametrize("layout, fields, size", [
    (P.IDENTITY, IDENTITY_FIELDS, 40), (P.STATUS, STATUS_FIELDS, 76)])
def test_identity_and_status_follow_the_specification(layout, fields, size):
    assert [(f.name, f.kind) for f in layout.fields] == fields
    assert layout.size == layout.dtype.itemsize == size


def test_layouts_give_gateware_struct_layouts():
    from amaranth.hdl import unsigned

    from odoscope.rtl.layout import struct_from
    for layout in (P.IDENTITY, P.STATUS, P.WRITE_PAIR, P.PAGE_REPLY_HEADER,
                   *P.REQUEST_ARGS.values()):
        struct = struct_from(layout)
        assert struct.size == 8 * layout.size
        offsets = layout.offsets()
        for f in layout.fields:
            assert struct[f.name].offset == 8 * offsets[f.name]
            assert struct[f.name].shape == unsigned(f.bits)
    assert struct_from(P.STATUS)["append_row"].offset == 8 * 32


def test_pack_and_unpack_of_a_layout_are_little_endian():
    values = {"magic": P.IDENTITY_MAGIC, "protocol_version": 1, "n_odometers": 3,
              "blocks": 4096, "imu_baud": 460800}
    raw = P.pack(P.IDENTITY, values)
    assert raw[:4] == b"ODOL" and raw[16] == 3 and raw[28:32] == (4096).to_bytes(4, "little")
    assert raw[36:40] == (460800).to_bytes(4, "little")
    got = P.unpack(P.IDENTITY, raw)
    assert {k: got[k] for k in values} == values and got["clock_hz"] == 0
    with pytest.raises(P.ProtocolError, match=r"^identity is 40 bytes, not 39$") as e:
        P.unpack(P.IDENTITY, raw[:-1])
    assert e.value.status is P.Status.BAD_LENGTH
    with pytest.raises(ValueError, match=r"^status: state must be in 0\.\.255, not 256$"):
        P.pack(P.STATUS, {"state": 256})
    with pytest.raises(ValueError, match=r"^status: no field 'bogus'$"):
        P.pack(P.STATUS, {"bogus": 1})


def test_argument_lengths_per_command():
    expected = {
        P.Command.IDENTIFY: (0, 0, 1), P.Command.READ_CONFIG: (0, 0, 1),
        P.Command.WRITE_CONFIG: (5, 250, 5), P.Command.ARM: (0, 0, 1),
        P.Command.STOP: (0, 0, 1), P.Command.STATUS: (0, 0, 1),
        P.Command.READ_PAGES: (8, 8, 1), P.Command.ERASE_ALL: (4, 4, 1)}
    assert {c: tuple(P.request_args_length(c)) for c in P.Command} == expected
    assert [f.name for f in P.REQUEST_ARGS[P.Command.READ_PAGES].fields] == ["start_row",
                                                                           "count"]
    assert [f.name for f in P.REQUEST_ARGS[P.Command.ERASE_ALL].fields] == ["token"]
    assert P.request_args_length(P.Command.WRITE_CONFIG).ok(250)
    assert not P.request_args_length(P.Command.WRITE_CONFIG).ok(255)
    with pytest.raises(ValueError):
        P.request_args_length(0x09)


# --------------------------------------------------------------------------- errors


def check_error(call, status, message, **attrs):
    with pytest.raises(P.ProtocolError, match="^" + re.escape(message) + "$") as e:
        call()
    assert e.value.status is status and e.value.message == message
    for k, v in attrs.items():
        assert getattr(e.value, k) == v


def test_decode_frame_errors_have_exact_messages():
    good = P.encode_request(P.Command.STATUS, 7)[:-1]
    body = cobs.decode(good)
    bad_crc = cobs.encode(body[:-2] + bytes([body[-2] ^ 1, body[-1]]))
    got = int.from_bytes(body[-2:], "little") ^ 1
    check_error(lambda: P.decode_frame(bad_crc), P.Status.BAD_CRC,
                f"CRC mismatch: frame has 0x{got:04X}, content gives "
                f"0x{ref_crc16(body[:-2]):04X}", command=P.NO_COMMAND, tag=0)
    check_error(lambda: P.decode_frame(b"\x05\x01\x02"), P.Status.BAD_FRAME,
                "frame is not valid COBS")
    check_error(lambda: P.decode_frame(b"\x02\x00\x01"), P.Status.BAD_FRAME,
                "frame is not valid COBS")
    check_error(lambda: P.decode_frame(cobs.encode(b"\x01\x02\x03")), P.Status.BAD_FRAME,
                "frame body of 3 bytes is shorter than 4 (command, tag, CRC)")
    check_error(lambda: P.decode_frame(b""), P.Status.BAD_FRAME,
                "frame body of 0 bytes is shorter than 4 (command, tag, CRC)")
    long = P.encode_frame(b"\x01" * 255)[:-1]
    check_error(lambda: P.decode_frame(long, max_body=256), P.Status.TOO_LONG,
                "frame body of 257 bytes is longer than 256")
    assert P.decode_frame(long) == b"\x01" * 255  # no limit: a reply
    assert P.decode_frame(P.encode_frame(b"\x01" * 254)[:-1], max_body=256) == b"\x01" * 254


def test_error_replies_echo_what_can_be_attributed():
    e = P.ProtocolError(P.Status.BAD_CRC, "x")
    assert e.reply() == ref_wire(b"\xff\x00\x01")
    with pytest.raises(P.ProtocolError) as e:
        P.parse_request(b"\x42\x07")
    assert e.value.reply() == ref_wire(b"\xc2\x07\x04")


def test_parse_request_errors_have_exact_messages():
    check_error(lambda: P.parse_request(b"\x01"), P.Status.BAD_FRAME,
                "request content of 1 bytes is shorter than 2 (command, tag)")
    check_error(lambda: P.parse_request(b"\x00\x05"), P.Status.UNKNOWN_COMMAND,
                "unknown command 0x00", command=0, tag=5)
    check_error(lambda: P.parse_request(b"\x7f\x05"), P.Status.UNKNOWN_COMMAND,
                "unknown command 0x7F", command=0x7F, tag=5)
    check_error(lambda: P.parse_request(b"\x07\x09" + bytes(7)), P.Status.BAD_LENGTH,
                "READ_PAGES takes 8 argument bytes, not 7", command=7, tag=9)
    check_error(lambda: P.parse_request(b"\x01\x09\x00"), P.Status.BAD_LENGTH,
                "IDENTIFY takes 0 argument bytes, not 1", command=1, tag=9)
    for n in (0, 4, 6, 251, 255):
        check_error(lambda n=n: P.parse_request(b"\x03\x01" + bytes(n)), P.Status.BAD_LENGTH,
                    f"WRITE_CONFIG takes 1..50 pairs of 5 bytes, not {n} bytes", command=3)


@pytest.mark.parametrize("command", list(P.Command))
def test_parse_request_takes_exactly_the_declared_lengths(command):
    spec = P.request_args_length(command)
    for n in range(0, 253):
        content = bytes([command, 3]) + bytes(range(n))
        if spec.ok(n):
            assert P.parse_request(content) == P.Request(command, 3, bytes(range(n)))
        else:
            with pytest.raises(P.ProtocolError) as e:
                P.parse_request(content)
            assert e.value.status is P.Status.BAD_LENGTH


def test_parse_reply_errors_have_exact_messages():
    check_error(lambda: P.parse_reply(b"\x81\x00"), P.Status.BAD_FRAME,
                "reply content of 2 bytes is shorter than 3 (command, tag, status)")
    check_error(lambda: P.parse_reply(b"\x01\x00\x00"), P.Status.BAD_FRAME,
                "0x01 is not a reply command byte")
    check_error(lambda: P.parse_reply(b"\x89\x00\x00"), P.Status.BAD_FRAME,
                "0x89 is not a reply command byte")
    check_error(lambda: P.parse_reply(b"\x81\x00\x0f"), P.Status.BAD_FRAME,
                "unknown status 15")


def test_encoders_refuse_what_cannot_be_sent():
    with pytest.raises(ValueError, match=r"^request body of 257 bytes is longer than 256$"):
        P.encode_request(P.Command.WRITE_CONFIG, 0, bytes(253))
    with pytest.raises(ValueError, match=r"^tag must be an integer in 0\.\.255, not 256$"):
        P.encode_request(P.Command.ARM, 256)
    with pytest.raises(ValueError, match=r"^command must be an integer in 0\.\.255, not -1$"):
        P.encode_reply(-1, 0, P.Status.OK)
    assert len(P.encode_request(P.Command.WRITE_CONFIG, 0, bytes(252))) - 1 \
        <= P.MAX_REQUEST_FRAME


# --------------------------------------------------------------------------- splitter


def frames_of(splitter: P.FrameSplitter, stream: bytes, chunks: list[int]) -> list:
    out, pos = [], 0
    for c in chunks:
        out += splitter.feed_events(stream[pos:pos + c])
        pos += c
    return out + splitter.feed_events(stream[pos:])


@FAST
@given(st.binary(max_size=600), st.binary(max_size=40), st.integers(0, 255),
       st.lists(st.integers(0, 64), max_size=20))
def test_garbage_then_a_frame_gives_that_frame_intact(garbage, args, tag, chunks):
    """A host sends 00h before a request; whatever came before, the request arrives."""
    content = bytes([P.Command.WRITE_CONFIG, tag]) + args
    splitter = P.FrameSplitter(P.MAX_REQUEST_FRAME)
    events = frames_of(splitter, garbage + b"\x00" + P.encode_frame(content), chunks)
    assert events and P.decode_frame(events[-1], max_body=P.MAX_REQUEST_BODY) == content
    assert splitter.pending == 0
    assert splitter.frames + splitter.oversize == len(events)
    one_shot = P.FrameSplitter(P.MAX_REQUEST_FRAME).feed_events(
        garbage + b"\x00" + P.encode_frame(content))
    assert [e if isinstance(e, bytes) else e.status for e in events] == \
        [e if isinstance(e, bytes) else e.status for e in one_shot]


def test_splitter_counts_empty_and_oversize_frames_in_stream_order():
    s = P.FrameSplitter(10)
    a, b = P.encode_frame(b"\x01\x02"), P.encode_frame(b"\x03\x04")
    long = b"\x0b" + b"\x11" * 10  # one COBS block of 10 bytes: valid, 11 bytes
    events = s.feed_events(b"\x00\x00" + a + long + b"\x00" + b + b"\x22" * 10)
    assert events[0] == a[:-1] and events[2] == b[:-1] and len(events) == 3
    assert events[1].status is P.Status.TOO_LONG
    assert events[1].message == "frame longer than 10 bytes"
    assert (s.frames, s.empty, s.oversize, s.pending) == (2, 2, 1, 10)
    assert s.feed(b"\x22" + b"\x33" * 5000 + b"\x00") == [] and s.oversize == 2
    assert s.pending == 0 and s.feed(a) == [a[:-1]]
    with pytest.raises(ValueError, match=r"^max_frame must be a positive integer, not 0$"):
        P.FrameSplitter(0)


def test_a_request_too_long_for_the_device_is_dropped_by_the_splitter_or_decoder():
    for n in range(250, 520):
        frame = P.encode_frame(b"\x01" * n)
        events = P.FrameSplitter(P.MAX_REQUEST_FRAME).feed_events(frame)
        assert len(events) == 1
        if isinstance(events[0], bytes):
            try:
                P.decode_frame(events[0], max_body=P.MAX_REQUEST_BODY)
                assert n + 2 <= P.MAX_REQUEST_BODY
            except P.ProtocolError as e:
                assert e.status is P.Status.TOO_LONG and n + 2 > P.MAX_REQUEST_BODY
        else:
            assert events[0].status is P.Status.TOO_LONG and n + 2 > P.MAX_REQUEST_BODY


def ref_ends_inside_block(frame: bytes) -> bool:
    """The gateware decoder's COBS error (rtl/cobs_decoder.py), byte by byte: ``left``
    data bytes of the current block still to come when the delimiter arrives."""
    left, in_frame = 0, False
    for b in frame:
        if not in_frame or left == 0:
            in_frame, left = True, b - 1
        else:
            left -= 1
    return left != 0


def test_an_oversize_frame_is_checked_as_cobs_while_it_is_dropped():
    """The order of decode_frame (COBS first, then TOO_LONG) for frames the splitter does
    not buffer; the expected status is the gateware decoder's rule, byte by byte."""
    rng = random.Random(300)
    cases = {
        "300 random non-zero bytes": bytes(rng.randrange(1, 256) for _ in range(300)),
        "last block announced before the limit": b"\x01" * 100 + b"\xff" + b"\x11" * 200,
        "last block announced after the limit": b"\x01" * 280 + b"\x30" + b"\x11" * 10,
        "valid, a block across the limit": b"\x01" * 250 + b"\x20" + b"\x11" * 31,
        "valid, full blocks": cobs.encode(b"\x11" * 600),
        "valid request of 300 content bytes": P.encode_frame(bytes(300))[:-1],
    }
    want = {"300 random non-zero bytes": P.Status.BAD_FRAME,
            "last block announced before the limit": P.Status.BAD_FRAME,
            "last block announced after the limit": P.Status.BAD_FRAME,
            "valid, a block across the limit": P.Status.TOO_LONG,
            "valid, full blocks": P.Status.TOO_LONG,
            "valid request of 300 content bytes": P.Status.TOO_LONG}
    for name, frame in cases.items():
        assert len(frame) > P.MAX_REQUEST_FRAME and 0 not in frame, name
        rule = P.Status.BAD_FRAME if ref_ends_inside_block(frame) else P.Status.TOO_LONG
        assert rule is want[name], name
        with pytest.raises(P.ProtocolError) as e:
            P.decode_frame(frame, max_body=P.MAX_REQUEST_BODY)
        assert e.value.status is want[name], name
        for cut in (1, 2, 254, 255, 258, 259, 260, 281, len(frame) - 1):
            s = P.FrameSplitter(P.MAX_REQUEST_FRAME)
            (event,) = s.feed_events(frame[:cut]) + s.feed_events(frame[cut:] + b"\x00")
            assert isinstance(event, P.ProtocolError) and event.status is want[name], name
            assert event.message == ("frame is not valid COBS" if rule is P.Status.BAD_FRAME
                                     else f"frame longer than {P.MAX_REQUEST_FRAME} bytes")
            assert (s.oversize, s.frames, s.pending) == (1, 0, 0)


@FIXED
@given(st.one_of(st.lists(st.integers(1, 255), min_size=200, max_size=400).map(bytes),
                 st.binary(min_size=196, max_size=396).map(cobs.encode)),
       st.lists(st.integers(0, 300), max_size=6))
def test_the_splitter_classifies_a_frame_of_200_to_400_bytes_as_decode_frame(frame, cuts):
    """For any frame and any chunking: an event in place of an oversize frame carries the
    status decode_frame gives the whole frame; a buffered frame is the frame itself."""
    s = P.FrameSplitter(P.MAX_REQUEST_FRAME)
    (event,) = frames_of(s, frame + b"\x00", cuts)
    try:
        P.decode_frame(frame, max_body=P.MAX_REQUEST_BODY)
        want = None
    except P.ProtocolError as e:
        want = e.status
    if isinstance(event, bytes):
        assert event == frame and len(frame) <= P.MAX_REQUEST_FRAME
    else:
        assert len(frame) > P.MAX_REQUEST_FRAME and event.status is want
    assert s.pending == 0 and s.frames + s.oversize == 1


def damaged(rng: random.Random, wire: bytes) -> bytes:
    """``wire`` (a frame without its delimiter) with one kind of damage."""
    w = bytearray(wire)
    kind = rng.randrange(4)
    if kind == 0:  # one byte flipped
        i = rng.randrange(len(w))
        w[i] ^= rng.randrange(1, 256)
    elif kind == 1:  # several bytes changed
        for i in rng.sample(range(len(w)), rng.randint(2, min(len(w), 6))):
            w[i] ^= rng.randrange(1, 256)
    elif kind == 2:  # truncated
        del w[rng.randrange(1, len(w)):]
    else:  # bytes inserted
        i = rng.randrange(len(w) + 1)
        w[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
    return bytes(w)


def accepted(stream: bytes) -> list[bytes]:
    out = []
    for e in P.FrameSplitter().feed_events(stream):
        if isinstance(e, bytes):
            try:
                out.append(P.decode_frame(e))
            except P.ProtocolError:
                pass
    return out


@FIXED
@given(st.binary(min_size=2, max_size=300), st.integers(0, 2**32 - 1))
def test_damaged_frames_are_rejected(content, seed):
    wire = P.encode_frame(content)[:-1]
    bad = damaged(random.Random(seed), wire)
    assert bad != wire
    # Only an inserted 00h next to the intact frame leaves it whole, and then it is good.
    intact = wire in bad.split(b"\x00")
    assert accepted(bad + b"\x00") == ([content] if intact else [])


@pytest.mark.parametrize("content", [b"\x01\x02", b"\x06\x00", b"\x83\x10\x00" + bytes(40),
                                     bytes(range(1, 60)), b"\x00" * 30])
def test_every_single_byte_error_is_rejected(content):
    wire = P.encode_frame(content)[:-1]
    for i in range(len(wire)):
        for x in range(1, 256):
            bad = bytearray(wire)
            bad[i] ^= x
            assert accepted(bytes(bad) + b"\x00") == [], (i, x)


def test_bulk_damage_loses_no_good_frame_and_passes_only_crc_collisions():
    """A stream of good frames with damaged copies among them: every good frame comes
    out intact and in order; a damaged one passes only as a CRC-16 collision (expected
    about 20000 / 65536 here)."""
    rng = random.Random(2024)
    stream, good, n_bad = bytearray(), [], 0
    for k in range(20000):
        content = bytes([rng.choice(list(P.Command)), k & 0xFF]) + rng.randbytes(
            rng.choice([0, 4, 8, 25, 250]))
        wire = P.encode_frame(content)
        if rng.random() < 0.3:
            good.append(content)
            stream += wire
        else:
            n_bad += 1
            stream += damaged(rng, wire[:-1]) + b"\x00"
    got = accepted(bytes(stream))
    it = iter(got)
    assert all(any(g == x for x in it) for g in good)  # good frames, in order, intact
    assert len(got) - len(good) <= 4
    assert n_bad > 13000


# --------------------------------------------------------------------------- registers


def f32_rule_ref(rule: str, bits: int) -> bool:
    """The f32 rules stated on the float value itself."""
    v = struct.unpack("<f", bits.to_bytes(4, "little"))[0]
    if not math.isfinite(v):
        return False
    if rule == "positive":
        return v > 0
    if rule == "non_negative":
        return v > 0 or (v == 0 and math.copysign(1.0, v) > 0)
    return True


SPECIAL_F32 = {
    # bits: (finite, positive, non_negative), written by hand
    0x00000000: (True, False, True),     # +0.0
    0x80000000: (True, False, False),    # -0.0
    0x00000001: (True, True, True),      # smallest subnormal
    0x007FFFFF: (True, True, True),      # largest subnormal
    0x807FFFFF: (True, False, False),    # negative subnormal
    0x3F800000: (True, True, True),      # 1.0
    0xBF800000: (True, False, False),    # -1.0
    0x7F7FFFFF: (True, True, True),      # largest finite
    0xFF7FFFFF: (True, False, False),
    0x7F800000: (False, False, False),   # +inf
    0xFF800000: (False, False, False),   # -inf
    0x7FC00000: (False, False, False),   # quiet NaN
    0xFFC00000: (False, False, False),
    0x7F800001: (False, False, False),   # signalling NaN
    0xFFFFFFFF: (False, False, False),
}


@pytest.mark.parametrize("rule", ["finite", "positive", "non_negative"])
def test_f32_rules_on_special_values(rule):
    reg = P.Register("X", 0, "f32", 0, 2**32 - 1, 0x3F800000, f32_rule=rule)
    col = ["finite", "positive", "non_negative"].index(rule)
    for bits, want in SPECIAL_F32.items():
        assert reg.check(bits) is want[col], hex(bits)
        assert f32_rule_ref(rule, bits) is want[col], hex(bits)
    assert not reg.check(-1) and not reg.check(2**32) and not reg.check(True)


@FAST
@given(st.integers(0, 2**32 - 1))
def test_f32_rules_match_the_value_reference(bits):
    for rule in ("finite", "positive", "non_negative"):
        reg = P.Register("X", 0, "f32", 0, 2**32 - 1, 0x3F800000, f32_rule=rule)
        assert reg.check(bits) is f32_rule_ref(rule, bits)


MAPS = [(1, {}), (3, {}), (8, {}), (16, {}), (3, {"short_width": 2}),
        (3, {"short_width": 12}), (3, {"short_width": 32}), (4, {"filter_width": 1}),
        (2, {"timeout_width": 32}), (2, {"timeout_width": 4}), (16, {"short_width": 16})]


@pytest.mark.parametrize("n, kw", MAPS)
def test_register_map_follows_the_core_parameters(n, kw):
    from amaranth.hdl import Shape

    from odoscope.rtl.core_interface import CoreControlSignature
    regs = P.register_map(n, **kw)
    sig = CoreControlSignature(n, **kw)
    width = {name: Shape.cast(sig.members[name].shape).width
             for name in ("sd", "enable_mask", "filter_cycles", "imu_timeout")}
    assert [r.address for r in regs] == list(range(7 + 2 * n))
    names = [r.name for r in regs]
    assert names == ["SAMPLING_DISTANCE", "ENABLE_MASK", "FILTER_CYCLES", "IMU_TIMEOUT",
                     "IMU_BAUD", "ODOMETER_RADIUS", "PIPE_OUTER_DIAMETER",
                     *[f"COUNTS_PER_M_{i}" for i in range(n)],
                     *[f"ANGLE_DEG_{i}" for i in range(n)]]
    by = {r.name: r for r in regs}
    for name, signal, lo in [("SAMPLING_DISTANCE", "sd", 1), ("ENABLE_MASK", "enable_mask", 1),
                             ("FILTER_CYCLES", "filter_cycles", 0),
                             ("IMU_TIMEOUT", "imu_timeout", 1)]:
        r = by[name]
        assert (r.lo, r.hi) == (lo, 2 ** width[signal] - 1)
        assert r.check(r.lo) and r.check(r.hi) and not r.check(r.hi + 1)
        assert r.check(r.reset) and (lo == 0 or not r.check(lo - 1))
    sw = kw.get("short_width", 20)
    assert by["SAMPLING_DISTANCE"].hi == 2 ** (sw - 1) - 1
    assert by["SAMPLING_DISTANCE"].reset == min(800, 2 ** (sw - 1) - 1)
    assert by["ENABLE_MASK"].reset == 2**n - 1
    assert by["IMU_TIMEOUT"].reset == min(2 ** kw.get("timeout_width", 24) - 1, 2_500_000)
    header_fields = {f.name: f for f in F.SESSION_HEADER.fields}
    for r in regs:
        assert r.check(r.reset), r.name
        if r.header_field is not None:
            f = header_fields[r.header_field]
            assert (f.kind == "f32") == (r.kind == "f32"), r.name
            assert (r.header_index is None) == (f.count == 1), r.name
            assert r.header_index is None or r.header_index < n
            assert r.header_offset() == F.SESSION_HEADER.offsets()[f.name] + (
                (r.header_index or 0) * f.item_size)
    assert len({r.header_offset() for r in regs if r.header_field}) == 4 + 2 * n
    angles = [struct.unpack("<f", by[f"ANGLE_DEG_{i}"].reset.to_bytes(4, "little"))[0]
              for i in range(n)]
    assert angles == [float(np.float32(360 * i / n)) for i in range(n)]
    assert len(regs) <= P.MAX_WRITES  # one WRITE_CONFIG can set every register


def test_register_resets_and_range_checks_of_the_default_core():
    by = {r.name: r for r in P.register_map(3)}
    assert P.config_defaults(by.values()) == {
        "SAMPLING_DISTANCE": 800, "ENABLE_MASK": 7, "FILTER_CYCLES": 3,
        "IMU_TIMEOUT": 2_500_000, "IMU_BAUD": 460800,
        "ODOMETER_RADIUS": struct.unpack("<I", struct.pack("<f", 0.1365))[0],
        "PIPE_OUTER_DIAMETER": struct.unpack("<I", struct.pack("<f", 0.27305))[0],
        **{f"COUNTS_PER_M_{i}": 0x479C4000 for i in range(3)},   # 80000.0
        "ANGLE_DEG_0": 0, "ANGLE_DEG_1": 0x42F00000, "ANGLE_DEG_2": 0x43700000}
    sd, mask, baud = by["SAMPLING_DISTANCE"], by["ENABLE_MASK"], by["IMU_BAUD"]
    assert [sd.check(v) for v in (0, 1, 524287, 524288, -1)] == [False, True, True, False,
                                                                 False]
    assert [mask.check(v) for v in (0, 1, 7, 8)] == [False, True, True, False]
    assert [baud.check(v) for v in (115200, 230400, 460800, 921600)] == [True] * 4
    assert [baud.check(v) for v in (115199, 115201, 300000, 921601, 0)] == [False] * 5
    assert (baud.lo, baud.hi) == (115200, 921600)
    assert by["ODOMETER_RADIUS"].f32_rule == "positive"
    assert by["PIPE_OUTER_DIAMETER"].f32_rule == "non_negative"
    assert by["COUNTS_PER_M_1"].f32_rule == "positive" and by["ANGLE_DEG_1"].f32_rule == "finite"


def test_register_map_parameters_are_checked():
    with pytest.raises(ValueError, match=r"^n_odometers must be an integer in 1\.\.16, not 0$"):
        P.register_map(0)
    with pytest.raises(ValueError, match=r"^short_width must be an integer in 2\.\.32, not 1$"):
        P.register_map(3, short_width=1)
    with pytest.raises(ValueError, match=r"^imu_baud must be one of 115200, 230400, 460800, "
                       r"921600, not 9600$"):
        P.register_map(3, imu_baud=9600)
    for baud in P.IMU_BAUDS:
        assert {r.name: r for r in P.register_map(3, imu_baud=baud)}["IMU_BAUD"].reset == baud
    bad = r"^imu_bauds must be distinct bauds of 115200, 230400, 460800, 921600, not "
    for imu_bauds, text in [((), r"\(\)"), ((115200, 9600), r"\(115200, 9600\)"),
                            ((460800, 460800), r"\(460800, 460800\)"), (7, "7"),
                            ((True,), r"\(True,\)")]:
        with pytest.raises(ValueError, match=bad + text + "$"):
            P.register_map(3, imu_bauds=imu_bauds)
    with pytest.raises(ValueError, match=r"^imu_baud must be one of 115200, 230400, "
                       r"not 460800$"):
        P.register_map(3, imu_bauds=(230400, 115200))
    with pytest.raises(ValueError, match=r"^register X: reset 0x0 fails its check$"):
        P.Register("X", 0, "uint", 1, 5, 0)
    with pytest.raises(ValueError, match=r"^register X: f32_rule None does not fit kind f32$"):
        P.Register("X", 0, "f32", 0, 2**32 - 1, 0)


def bits(x: float) -> int:
    return struct.unpack("<I", struct.pack("<f", x))[0]


def test_header_from_registers_is_the_header_built_by_hand():
    regs = P.register_map(3)
    values = {"SAMPLING_DISTANCE": 1234, "ENABLE_MASK": 0b101, "ODOMETER_RADIUS": bits(0.125),
              "PIPE_OUTER_DIAMETER": bits(0.0), "COUNTS_PER_M_0": bits(79000.5),
              "COUNTS_PER_M_1": bits(80000.0), "COUNTS_PER_M_2": bits(81000.25),
              "ANGLE_DEG_0": bits(-10.5), "ANGLE_DEG_1": bits(110.0),
              "ANGLE_DEG_2": bits(230.0), "FILTER_CYCLES": 9}
    got = P.header_from_registers(regs, values, clock_hz=48_000_000, firmware_id=0xABCD,
                                  session_id=640)
    want = F.SessionHeader(n_odometers=3, sampling_distance=1234,
                           counts_per_m=(79000.5, 80000.0, 81000.25),
                           angle_deg=(-10.5, 110.0, 230.0), odometer_radius_m=0.125,
                           clock_hz=48_000_000, enable_mask=0b101, pipe_outer_diameter_m=0.0,
                           session_id=640, firmware_id=0xABCD)
    assert got == want and got.pack().tobytes() == want.pack().tobytes()
    raw = got.pack()
    assert raw["counts_per_m"].view("<u4")[:3].tolist() == [
        values[f"COUNTS_PER_M_{i}"] for i in range(3)]


def test_header_from_registers_with_the_reset_values():
    regs = P.register_map(8)
    got = P.header_from_registers(regs, {}, clock_hz=50_000_000, firmware_id=1)
    want = F.SessionHeader(n_odometers=8, sampling_distance=800, counts_per_m=(80000.0,) * 8,
                           angle_deg=tuple(45.0 * i for i in range(8)),
                           odometer_radius_m=float(np.float32(0.1365)), clock_hz=50_000_000,
                           enable_mask=255,
                           pipe_outer_diameter_m=float(np.float32(0.27305)), firmware_id=1)
    assert got == want


def test_header_from_registers_refuses_bad_values_by_name():
    regs = P.register_map(3)
    with pytest.raises(ValueError, match=r"^no register 'SD'$"):
        P.header_from_registers(regs, {"SD": 1}, clock_hz=1, firmware_id=0)
    with pytest.raises(ValueError, match=r"^register COUNTS_PER_M_2: value 2139095040 is "
                       r"outside its range \(finite, > 0\)$"):
        P.header_from_registers(regs, {"COUNTS_PER_M_2": 0x7F800000}, clock_hz=1,
                                firmware_id=0)


# --------------------------------------------------------------------------- WRITE_CONFIG


def test_pack_write_config_is_address_then_value_le():
    assert P.pack_write_config([(0, 800), (4, 0x11223344)]) == \
        b"\x00\x20\x03\x00\x00\x04\x44\x33\x22\x11"
    assert P.unpack_write_config(P.pack_write_config([(0, 800), (4, 7)])) == [(0, 800), (4, 7)]
    with pytest.raises(ValueError, match=r"^WRITE_CONFIG takes 1\.\.50 pairs, not 0$"):
        P.pack_write_config([])
    with pytest.raises(ValueError, match=r"^WRITE_CONFIG takes 1\.\.50 pairs, not 51$"):
        P.pack_write_config([(0, 1)] * 51)
    with pytest.raises(ValueError, match=r"^address must be an integer in 0\.\.255, not 256$"):
        P.pack_write_config([(256, 1)])
    with pytest.raises(ValueError, match=r"^value must be an integer in 0\.\.4294967295, "
                       r"not 4294967296$"):
        P.pack_write_config([(0, 2**32)])


def test_the_imu_baud_register_takes_the_builds_bauds():
    """imu_bauds (any non-empty subset of IMU_BAUDS, in any order) are the IMU_BAUD
    register's choices, lo and hi; check_write_config refuses the others OUT_OF_RANGE;
    every other register is as in the default map."""
    default = P.register_map(3)
    assert P.register_map(3, imu_bauds=P.IMU_BAUDS) == default
    for k in range(1, len(P.IMU_BAUDS) + 1):
        for subset in itertools.combinations(P.IMU_BAUDS, k):
            regs = P.register_map(3, imu_baud=subset[-1], imu_bauds=subset[::-1])
            by = {r.name: r for r in regs}
            baud = by["IMU_BAUD"]
            assert (baud.choices, baud.lo, baud.hi, baud.reset) == (
                subset, subset[0], subset[-1], subset[-1])
            assert [r for r in regs if r.name != "IMU_BAUD"] == \
                [r for r in default if r.name != "IMU_BAUD"]
            for value in (*P.IMU_BAUDS, 0, 300000, subset[0] + 1):
                args = P.pack_write_config([(0, 100), (baud.address, value)])
                if value in subset:
                    assert P.check_write_config(regs, args)[1] == (baud, value)
                    continue
                with pytest.raises(P.ProtocolError) as e:
                    P.check_write_config(regs, args)
                assert e.value.status is P.Status.OUT_OF_RANGE and e.value.data == b"\x01"
    regs = P.register_map(3, imu_baud=230400, imu_bauds=(115200, 230400))
    check_error(lambda: P.check_write_config(regs, P.pack_write_config([(4, 460800)])),
                P.Status.OUT_OF_RANGE,
                "pair 0: IMU_BAUD does not take 0x00070800 (one of 115200, 230400)",
                data=b"\x00")


def test_check_write_config_names_the_first_bad_pair():
    regs = P.register_map(3)
    args = P.pack_write_config([(0, 100), (5, bits(0.2)), (13, 1), (0, 0)])
    check_error(lambda: P.check_write_config(regs, args), P.Status.BAD_REGISTER,
                "pair 2: no register at address 13", data=b"\x02",
                command=P.Command.WRITE_CONFIG)
    args = P.pack_write_config([(0, 100), (4, 115201), (13, 1)])
    check_error(lambda: P.check_write_config(regs, args), P.Status.OUT_OF_RANGE,
                "pair 1: IMU_BAUD does not take 0x0001C201 (one of 115200, 230400, 460800, "
                "921600)", data=b"\x01")
    args = P.pack_write_config([(6, 0x80000000)])
    check_error(lambda: P.check_write_config(regs, args), P.Status.OUT_OF_RANGE,
                "pair 0: PIPE_OUTER_DIAMETER does not take 0x80000000 (finite, >= 0)",
                data=b"\x00")
    ok = P.check_write_config(regs, P.pack_write_config([(1, 3), (12, bits(-1.0)), (1, 4)]))
    assert [(r.name, v) for r, v in ok] == [("ENABLE_MASK", 3), ("ANGLE_DEG_2", 0xBF800000),
                                            ("ENABLE_MASK", 4)]


# --------------------------------------------------------------------------- state rules


def test_state_refusals_of_every_command():
    S, C = P.State, P.Command
    B, R, L = P.Status.BUSY, P.Status.NOT_READY, P.Status.NOT_LOGGING
    #            STARTING IDLE  LOGGING FINISHING ERASING FAILED
    table = {
        C.IDENTIFY: [None, None, None, None, None, None],
        C.READ_CONFIG: [None, None, None, None, None, None],
        C.WRITE_CONFIG: [None, None, B, B, B, None],
        C.ARM: [R, None, B, B, B, R],
        C.STOP: [L, L, None, L, L, L],
        C.STATUS: [None, None, None, None, None, None],
        C.READ_PAGES: [R, None, None, None, B, R],
        C.ERASE_ALL: [R, None, B, B, B, R],
    }
    for command, row in table.items():
        assert [P.command_state_error(command, s) for s in S] == row, command.name
    assert P.command_state_error(C.ARM, S.IDLE, flash_full=True) is P.Status.FLASH_FULL
    assert P.command_state_error(C.ARM, S.LOGGING, flash_full=True) is B
    assert P.command_state_error(C.ERASE_ALL, S.IDLE, flash_full=True) is None


def test_read_pages_range_check():
    pages = 4096 * 64
    assert P.read_pages_error(0, 1, pages) is None
    assert P.read_pages_error(pages - 1, 1, pages) is None
    assert P.read_pages_error(0, pages, pages) is None
    for start, count in [(0, 0), (pages, 1), (pages - 1, 2), (2**32 - 1, 2), (0, 2**24 + 1)]:
        assert P.read_pages_error(start, count, pages) is P.Status.BAD_ADDRESS
    assert P.read_pages_error(0, 2**24, 2**24) is None
    assert P.read_pages_error(0, 2**24 + 1, 2**25) is P.Status.BAD_ADDRESS


# --------------------------------------------------------------------------- docs


def test_markdown_covers_every_command_status_and_register():
    text = P.protocol_markdown()
    for c in P.Command:
        assert f"### 0x{c.value:02X} {c.name}" in text
    for s in P.Status:
        assert f"| {s.value} | `{s.name}` |" in text
    for r in P.register_map(3):
        assert f"| {r.address} | `{r.name}` |" in text
    for f in (*P.IDENTITY.fields, *P.STATUS.fields):
        assert f"`{f.name}`" in text
    assert "0x29B1" in text and "N=16: 39" in text


def test_docs_protocol_md_is_up_to_date():
    doc = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
    assert doc.read_text() == P.protocol_markdown(), "run: make docs"


def test_the_transient_busy_of_arm_and_erase_all_is_documented():
    """The gateware answers ARM with BUSY in IDLE when the recorder cannot take the arm,
    and ERASE_ALL with BUSY when the erase does not start within 15 clocks: not refusals
    by state (command_state_error gives None), so their commands' texts say it."""
    assert P.command_state_error(P.Command.ARM, P.State.IDLE) is None
    assert P.command_state_error(P.Command.ERASE_ALL, P.State.IDLE) is None
    arm, erase = P.COMMANDS[P.Command.ARM], P.COMMANDS[P.Command.ERASE_ALL]
    assert "answers BUSY in IDLE when the recorder cannot take the arm" in arm.doc
    assert "BUSY when the flash manager does not start the erase" in erase.doc
    assert "within 15 clocks" in erase.doc
    assert P.Status.BUSY in arm.errors and P.Status.BUSY in erase.errors
    assert "ARM and ERASE_ALL also" in P.STATUS_DOC[P.Status.BUSY]


def test_no_command_reply_byte_is_never_a_command_reply():
    """Command 0x7F would make its reply byte 0xFF, the NO_COMMAND reply: no command
    code equals NO_COMMAND without the reply flag."""
    assert all(c & ~P.REPLY_FLAG != P.NO_COMMAND & ~P.REPLY_FLAG for c in P.Command)
    assert all(not c & P.REPLY_FLAG for c in P.Command)


def test_one_write_config_sets_every_register_of_the_largest_map():
    assert len(P.register_map(F.MAX_ODOMETERS)) <= P.MAX_WRITES
