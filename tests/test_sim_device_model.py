"""The reference logger on the command link: every rule of docs/protocol.md, and the
flash it writes against host.image's own session writer and host.reader."""

import numpy as np
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_host_protocol import ref_ends_inside_block  # the gateware decoder's COBS rule

from odoscope.host import protocol as p
from odoscope.host.format import NandGeometry, SessionHeader
from odoscope.host.image import FlashImage, build_header_page
from odoscope.host.reader import read_image
from odoscope.sim.device_model import DeviceModel
from odoscope.sim.streams import CountStream

SMALL = NandGeometry(blocks=8)
C = p.Command
S = p.Status


def replies(data: bytes) -> list[p.Reply]:
    return [p.parse_reply(p.decode_frame(f)) for f in p.FrameSplitter().feed(data)]


def ask(model, command, tag=7, args=b"") -> list[p.Reply]:
    return replies(model.feed(p.encode_request(command, tag, args)))


def one(model, command, tag=7, args=b"") -> p.Reply:
    (r,) = ask(model, command, tag, args)
    return r


def records_for(header: SessionHeader, count: int, start: int = 0) -> np.ndarray:
    rec = np.zeros(count, header.record.dtype)
    rec["sample_index"] = np.arange(start, start + count)
    rec["position"] = np.arange(start, start + count) + 1
    rec["long"] = (np.arange(start, start + count)[:, None] + 1) * 800
    rec["status"] = 4  # IMU_STALE
    return rec


def read_args(start, count):
    return p.pack(p.READ_PAGES_ARGS, {"start_row": start, "count": count})


# --------------------------------------------------------------------------- framing


def test_frames_that_cannot_be_attributed_get_no_command_tag_0_and_change_nothing():
    m = DeviceModel(geometry=SMALL)
    good = p.encode_request(C.ARM, 5)
    body = bytearray(good[:-1])
    body[2] ^= 0x01  # inside the COBS data: the CRC no longer matches
    cases = {
        bytes(body) + b"\x00": S.BAD_CRC,
        b"\x05\x01\x02\x00": S.BAD_FRAME,          # code byte pointing past the end
        p.encode_frame(b"\x04")[:-1] + b"\x00": S.BAD_FRAME,  # content of 1 byte
        b"\x01" * 300 + b"\x00": S.TOO_LONG,
    }
    for frame, status in cases.items():
        (r,) = replies(m.feed(frame))
        assert (r.command, r.tag, r.status, r.data) == (p.NO_COMMAND, 0, status, b"")
    assert m.state is p.State.IDLE and m.pages_written == 0
    assert m.status()["link_errors"] == 4


def test_empty_frames_get_no_reply_and_a_leading_delimiter_resynchronises():
    m = DeviceModel(geometry=SMALL)
    assert m.feed(b"\x00\x00\x00") == b""
    (r,) = replies(m.feed(b"\x00" + p.encode_request(C.STATUS, 9)))
    assert (r.command, r.tag, r.status) == (C.STATUS, 9, S.OK)


def test_the_longest_request_is_taken_and_one_byte_more_is_too_long():
    m = DeviceModel(geometry=SMALL)
    longest = p.encode_frame(bytes([C.STATUS, 1]) + b"\x11" * p.MAX_REQUEST_ARGS)
    (r,) = replies(m.feed(longest))
    assert (r.command, r.status) == (C.STATUS, S.BAD_LENGTH)  # taken as a frame
    over = p.encode_frame(bytes([C.STATUS, 1]) + b"\x11" * (p.MAX_REQUEST_ARGS + 1))
    (r,) = replies(m.feed(over))
    assert (r.command, r.tag, r.status) == (p.NO_COMMAND, 0, S.TOO_LONG)


def test_unknown_command_and_bad_lengths_echo_command_and_tag():
    m = DeviceModel(geometry=SMALL)
    (frame,) = p.FrameSplitter().feed(m.feed(p.encode_request(0x33, 44)))
    assert p.decode_frame(frame) == bytes([0x33 | p.REPLY_FLAG, 44, S.UNKNOWN_COMMAND])
    wrong = {C.IDENTIFY: b"\x00", C.READ_CONFIG: b"\x00", C.WRITE_CONFIG: b"\x00" * 4,
             C.ARM: b"\x00", C.STOP: b"\x00", C.STATUS: b"\x00" * 3,
             C.READ_PAGES: b"\x00" * 7, C.ERASE_ALL: b"WIP"}
    for command, args in wrong.items():
        r = one(m, command, 3, args)
        assert (r.command, r.tag, r.status, r.data) == (command, 3, S.BAD_LENGTH, b"")
    r = one(m, C.WRITE_CONFIG, 3, b"\x00" * (5 * p.MAX_WRITES + 1))
    assert r.status is S.BAD_LENGTH
    assert m.state is p.State.IDLE and m.pages_written == 0


# --------------------------------------------------------------------------- commands


def test_identify_gives_the_geometry_versions_and_ready_state():
    m = DeviceModel(4, geometry=SMALL, clock_hz=48_000_000, firmware_id=0x1234)
    r = one(m, C.IDENTIFY)
    ident = p.unpack(p.IDENTITY, r.data)
    assert ident["magic"] == int.from_bytes(b"ODOL", "little")
    assert (ident["protocol_version"], ident["n_odometers"], ident["clock_hz"]) == \
        (1, 4, 48_000_000)
    assert (ident["page_size"], ident["spare_size"], ident["pages_per_block"],
            ident["blocks"]) == (2048, 64, 64, 8)
    assert ident["nand_ready"] == 1 and ident["firmware_id"] == 0x1234
    assert ident["imu_baud"] == 0  # the IMU is not configured
    m.imu_flags = p.StatusFlag.IMU_CONFIGURED
    m.values["IMU_BAUD"] = 921600
    assert p.unpack(p.IDENTITY, one(m, C.IDENTIFY).data)["imu_baud"] == 921600
    starting = DeviceModel(geometry=SMALL, state=p.State.STARTING)
    assert p.unpack(p.IDENTITY, one(starting, C.IDENTIFY).data)["nand_ready"] == 0
    starting.fail_startup()
    assert p.unpack(p.IDENTITY, one(starting, C.IDENTIFY).data)["nand_ready"] == 2


def test_read_config_gives_every_register_in_address_order():
    m = DeviceModel(2, geometry=SMALL)
    data = one(m, C.READ_CONFIG).data
    regs = p.register_map(2)
    assert len(data) == 4 * len(regs) == 44
    got = [int.from_bytes(data[4 * i:4 * i + 4], "little") for i in range(len(regs))]
    assert got[0] == 800 and got[1] == 3 and got[4] == 460800
    assert got[9] == p.f32_bits(0.0) and got[10] == p.f32_bits(180.0)


def test_write_config_is_atomic_and_names_the_first_bad_pair():
    m = DeviceModel(3, geometry=SMALL)
    before = dict(m.values)
    sd, mask = 0, 1
    bad_range = p.pack_write_config([(sd, 1000), (mask, 8), (sd, 0)])
    r = one(m, C.WRITE_CONFIG, 1, bad_range)
    assert (r.status, r.data) == (S.OUT_OF_RANGE, b"\x01")
    bad_reg = p.pack_write_config([(sd, 1000), (mask, 3), (13, 0)])
    r = one(m, C.WRITE_CONFIG, 1, bad_reg)
    assert (r.status, r.data) == (S.BAD_REGISTER, b"\x02")
    assert m.values == before
    nan, minus_zero = 0x7FC00000, 0x80000000
    r = one(m, C.WRITE_CONFIG, 1, p.pack_write_config([(6, minus_zero)]))
    assert (r.status, r.data) == (S.OUT_OF_RANGE, b"\x00")
    r = one(m, C.WRITE_CONFIG, 1, p.pack_write_config([(7, nan)]))
    assert r.status is S.OUT_OF_RANGE
    r = one(m, C.WRITE_CONFIG, 1, p.pack_write_config([(4, 460801)]))
    assert r.status is S.OUT_OF_RANGE
    ok = p.pack_write_config([(sd, 1000), (sd, 1200), (6, 0), (7, p.f32_bits(81000.5))])
    assert one(m, C.WRITE_CONFIG, 1, ok).status is S.OK
    assert m.values["SAMPLING_DISTANCE"] == 1200  # applied in order
    assert m.values["PIPE_OUTER_DIAMETER"] == 0 and m.values["COUNTS_PER_M_0"] == \
        p.f32_bits(81000.5)


def test_state_rules_busy_not_logging_not_ready():
    m = DeviceModel(geometry=SMALL, instant=False)
    token = p.pack(p.ERASE_ALL_ARGS, {"token": p.ERASE_TOKEN})
    write = p.pack_write_config([(0, 900)])
    assert one(m, C.STOP).status is S.NOT_LOGGING
    assert one(m, C.ARM).status is S.OK
    for state in (p.State.LOGGING, p.State.FINISHING):
        assert m.state is state
        assert one(m, C.ARM).status is S.BUSY
        assert one(m, C.WRITE_CONFIG, 1, write).status is S.BUSY
        assert one(m, C.ERASE_ALL, 1, token).status is S.BUSY
        assert one(m, C.STATUS).status is S.OK
        assert len(ask(m, C.READ_PAGES, 1, read_args(0, 2))) == 2  # allowed
        if state is p.State.LOGGING:
            assert one(m, C.STOP).status is S.OK
    assert one(m, C.STOP).status is S.NOT_LOGGING  # finishing is no session
    m.complete()
    assert m.state is p.State.IDLE
    assert one(m, C.ERASE_ALL, 1, token).status is S.OK
    assert m.state is p.State.ERASING
    assert one(m, C.ARM).status is S.BUSY
    assert one(m, C.ERASE_ALL, 1, token).status is S.BUSY
    m.complete()
    assert one(m, C.ERASE_ALL, 1, b"WIPF").status is S.BAD_TOKEN

    s = DeviceModel(geometry=SMALL, state=p.State.STARTING)
    for command, args in ((C.ARM, b""), (C.ERASE_ALL, token), (C.READ_PAGES, read_args(0, 1))):
        assert one(s, command, 1, args).status is S.NOT_READY
    assert one(s, C.ERASE_ALL, 1, b"XXXX").status is S.BAD_TOKEN  # token checked first
    assert one(s, C.WRITE_CONFIG, 1, write).status is S.OK  # configuration is allowed
    s.complete()
    assert one(s, C.ARM).status is S.OK
    f = DeviceModel(geometry=SMALL)
    f.fail_startup()
    assert one(f, C.ARM).status is S.NOT_READY
    assert p.unpack(p.STATUS, one(f, C.STATUS).data)["state"] == p.State.FAILED


def test_read_pages_bad_address_and_flash_error_end_the_range():
    m = DeviceModel(geometry=SMALL, read_errors={5})
    pages = SMALL.pages
    for start, count in ((0, 0), (pages, 1), (pages - 1, 2), (0, p.MAX_READ_PAGES + 1),
                         (2**32 - 1, 2)):
        (r,) = ask(m, C.READ_PAGES, 1, read_args(start, count))
        assert (r.status, r.data) == (S.BAD_ADDRESS, b"")
    (r,) = ask(m, C.READ_PAGES, 1, read_args(pages - 1, 1))
    assert r.status is S.OK and r.data[:4] == (pages - 1).to_bytes(4, "little")
    got = ask(m, C.READ_PAGES, 2, read_args(3, 10))
    assert [x.status for x in got] == [S.OK, S.OK, S.FLASH_ERROR]
    assert got[-1].data == (5).to_bytes(4, "little")
    assert [int.from_bytes(x.data[:4], "little") for x in got] == [3, 4, 5]
    assert all(x.tag == 2 and x.command == C.READ_PAGES for x in got)


def test_requests_during_a_page_stream_wait_and_only_one_frame_is_kept():
    m = DeviceModel(geometry=SMALL)
    m.write(p.encode_request(C.READ_PAGES, 1, read_args(0, 20)))
    first = m.read(3000)  # the stream has begun
    m.write(p.encode_request(C.STATUS, 2) + p.encode_request(C.IDENTIFY, 3))
    rest = replies(first + m.read())
    assert [r.tag for r in rest] == [1] * 20 + [2]
    assert m.dropped_frames == 1
    assert one(m, C.IDENTIFY, 4).status is S.OK  # the link is free again
    m.counters["link_overruns"] = 2  # UART overruns add to the dropped frames
    assert p.unpack(p.STATUS, one(m, C.STATUS, 5).data)["link_overruns"] == 3


def test_status_fills_every_field():
    """Every STATUS field but the reserved ones comes from the model (its own state or
    ``counters``), and every counter given in ``counters`` reaches STATUS."""
    from odoscope.sim.device_model import EXTERNAL_COUNTERS
    m = DeviceModel(geometry=SMALL)
    names = {f.name for f in p.STATUS.fields if not f.name.startswith("reserved")}
    assert set(m.status()) == names
    for k, name in enumerate(EXTERNAL_COUNTERS):
        m.counters[name] = 100 + k
    st = p.unpack(p.STATUS, one(m, C.STATUS).data)
    assert {name: st[name] for name in EXTERNAL_COUNTERS} == {
        name: 100 + k for k, name in enumerate(EXTERNAL_COUNTERS)}


# --------------------------------------------------------------------------- sessions


def run_session(m, records, tag=1):
    assert one(m, C.ARM, tag).status is S.OK
    m.log(records)
    assert one(m, C.STOP, tag).status is S.OK


def test_sessions_are_written_as_host_image_writes_them():
    """Two sessions (the second after a factory bad block) with the configuration
    written over the link: the flash bit for bit as FlashImage.append_session writes
    the same sessions."""
    geometry = NandGeometry(blocks=6)
    m = DeviceModel(3, geometry=geometry, factory_bad_blocks={1})
    regs = p.register_map(3)
    write = p.pack_write_config([(0, 400), (7, p.f32_bits(80123.5)), (10, p.f32_bits(10.0))])
    assert one(m, C.WRITE_CONFIG, 1, write).status is S.OK
    header = p.header_from_registers(regs, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id)
    first = records_for(header, 42 * 70)  # 70 data pages: the session skips block 1
    second = records_for(header, 100)
    run_session(m, first)
    run_session(m, second)
    ref = FlashImage(geometry, factory_bad_blocks={1})
    w1 = ref.append_session(header, first)
    w2 = ref.append_session(header, second)
    assert (w1.header_row, w2.header_row) == (0, w1.end_row + 1)
    assert m.flash.tobytes() == ref.tobytes()
    st = m.status()
    assert st["session_id"] == w2.session_id and st["records"] == 100
    assert st["data_pages"] == 3 and st["append_row"] == w2.end_row + 1
    assert st["bad_blocks"] == 1
    assert m.end.records_written == 100 and m.end.bad_blocks == 1


def test_a_session_of_exactly_full_pages_and_one_without_records():
    m = DeviceModel(1, geometry=SMALL)
    header = p.header_from_registers(m.registers, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id)
    rpp = 2020 // header.record.size
    run_session(m, records_for(header, 2 * rpp))
    run_session(m, records_for(header, 0))
    ref = FlashImage(SMALL)
    ref.append_session(header, records_for(header, 2 * rpp))
    ref.append_session(header, records_for(header, 0))
    assert m.flash.tobytes() == ref.tobytes()
    assert m.status()["pages_written"] == 4 + 2


def test_arm_writes_the_header_from_the_registers_and_reports_it():
    flash = FlashImage(SMALL)
    flash.program(0, np.zeros(2112, np.uint8))  # a used page: the session goes after it
    m = DeviceModel(3, flash=flash)
    assert one(m, C.ARM).status is S.OK
    st = p.unpack(p.STATUS, one(m, C.STATUS).data)
    assert st["state"] == p.State.LOGGING and st["session_id"] == 1
    assert st["flags"] & p.StatusFlag.HEADER_WRITTEN
    header = p.header_from_registers(m.registers, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id, session_id=1)
    assert np.array_equal(m.flash.page(1), build_header_page(header))


def test_flash_full_keeps_the_last_page_for_the_end_and_refuses_the_next_arm():
    m = DeviceModel(3, geometry=NandGeometry(pages_per_block=4, blocks=2))
    header = p.header_from_registers(m.registers, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id)
    run_session(m, records_for(header, 42 * 7 + 5))  # rows 1..6 take 6 pages of 42
    st = m.status()
    assert st["records"] == 42 * 6 and st["lost_records"] == 42 + 5
    assert st["flags"] & p.StatusFlag.SESSION_FLASH_FULL
    assert st["flags"] & p.StatusFlag.FLASH_FULL
    assert m.end.end_flags & 1 and m.end.lost_records == 47
    r = one(m, C.ARM)
    assert r.status is S.FLASH_FULL
    assert m.pages_written == 8
    image = m.flash.tobytes()
    assert len(image) == 8 * 2112
    token = p.pack(p.ERASE_ALL_ARGS, {"token": p.ERASE_TOKEN})
    assert one(m, C.ERASE_ALL, 2, token).status is S.OK
    assert m.flash.tobytes() == b"\xff" * len(image)
    assert m.status()["append_row"] == 0 and one(m, C.ARM, 3).status is S.OK


def test_erase_all_skips_bad_blocks_and_restarts_at_the_first_good_one():
    m = DeviceModel(geometry=NandGeometry(blocks=4), factory_bad_blocks={0})
    header = p.header_from_registers(m.registers, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id)
    run_session(m, records_for(header, 500))
    bad = m.flash.page(1).copy()
    assert one(m, C.ERASE_ALL, 1, p.pack(p.ERASE_ALL_ARGS, {"token": p.ERASE_TOKEN})) \
        .status is S.OK
    assert np.array_equal(m.flash.page(1), bad)  # the factory bad block untouched
    assert all((m.flash.page(r) == 0xFF).all() for r in range(64, 128))
    assert m.status()["append_row"] == 64


def test_read_back_counts_corrected_bits_and_uncorrectable_sectors():
    m = DeviceModel(geometry=SMALL)
    header = p.header_from_registers(m.registers, m.values, clock_hz=m.clock_hz,
                                     firmware_id=m.firmware_id)
    run_session(m, records_for(header, 100))
    page = m.flash.page(1)
    ones = np.flatnonzero(np.unpackbits(page[:512]))[:3]  # 3 bits of sector 0 to clear
    mask = np.full(2112, 0xFF, np.uint8)
    for bit in ones:
        mask[bit // 8] &= ~np.uint8(0x80 >> (bit % 8))
    m.flash.program(1, mask)
    many = np.full(2112, 0xFF, np.uint8)
    many[1024 + 100:1024 + 110] = 0x00  # FFh padding of the last data page: 80 bits
    m.flash.program(3, many)
    got = ask(m, C.READ_PAGES, 1, read_args(0, 8))
    assert len(got) == 8
    st = m.status()
    assert (st["corrected_bits"], st["uncorrectable_sectors"]) == (3, 1)
    assert got[1].data[4:] == m.flash.page(1).tobytes()  # as stored: ECC not applied


def test_golden_model_records_logged_and_read_back_by_the_reader(tmp_path):
    m = DeviceModel(2, geometry=SMALL)
    assert one(m, C.WRITE_CONFIG, 1, p.pack_write_config([(0, 50)])).status is S.OK
    assert one(m, C.ARM).status is S.OK
    rng = np.random.default_rng(3)
    stream = CountStream(rng.integers(0, 8, (4000, 2)), 8)
    records = m.log_run(stream)
    assert len(records) > 200
    assert one(m, C.STOP).status is S.OK
    path = tmp_path / "model.img"
    path.write_bytes(m.flash.tobytes())
    image = read_image(path)
    assert image.header.sampling_distance == 50
    assert image.records.tobytes() == records.tobytes()
    assert image.session.complete


# --------------------------------------------------------------------------- garbage


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.binary(max_size=40), st.sampled_from([b"\x00", b"\x00\x00"]),
                          st.binary(min_size=250, max_size=300)), max_size=8))
def test_random_garbage_is_answered_per_the_spec_and_changes_nothing(chunks):
    """Any bytes: every non-empty frame gets exactly one reply, framing errors are
    NO_COMMAND with tag 0 and the status decode_frame gives, no exception, and nothing
    but a well-formed request changes the logger."""
    m = DeviceModel(geometry=SMALL)
    data = b"".join(chunks) + b"\x00"
    out = []
    for piece in data.split(b"\x00")[:-1]:  # one frame at a time, as a host sends them
        out += replies(m.feed(piece + b"\x00"))
    expected = []
    for f in data.split(b"\x00")[:-1]:
        if not f:
            continue
        try:
            p.decode_frame(f, max_body=p.MAX_REQUEST_BODY)
        except p.ProtocolError as e:
            expected.append((p.NO_COMMAND, 0, e.status))
            continue
        expected.append(None)  # a well-formed frame (chance 1 in 65536): not checked
    if None in expected:
        return
    assert [(r.command, r.tag, r.status) for r in out] == expected
    assert all(r.data == b"" for r in out)
    assert m.state is p.State.IDLE and m.pages_written == 0
    assert m.values == p.config_defaults(m.registers)


# --------------------------------------------------------------------------- oversize


def status_of(model: DeviceModel, frame: bytes, cut: int | None = None) -> p.Status:
    wire = frame + b"\x00"
    cut = len(wire) if cut is None else cut
    model.write(wire[:cut])
    model.write(wire[cut:])
    (r,) = replies(model.read())
    assert (r.command, r.tag, r.data) == (p.NO_COMMAND, 0, b"")
    return r.status


def test_an_oversize_frame_gets_the_gateware_status():
    """COBS is checked before the length, as the gateware's link does (its decoder flags
    a frame ending inside a block, the receiver puts that error before TOO_LONG)."""
    rng = np.random.default_rng(300)
    cases = [
        (bytes(rng.integers(1, 256, 300, dtype=np.uint8)), S.BAD_FRAME),
        (p.encode_frame(bytes(range(1, 201)) * 2)[:-1], S.TOO_LONG),  # valid COBS
        (b"\x01" * 100 + b"\xff" + b"\x11" * 200, S.BAD_FRAME),  # bad block before the limit
        (b"\x01" * 280 + b"\x30" + b"\x11" * 10, S.BAD_FRAME),  # bad block after the limit
        (b"\x01" * 250 + b"\x20" + b"\x11" * 31, S.TOO_LONG),  # a block across the limit
    ]
    m = DeviceModel(geometry=SMALL)
    for frame, want in cases:
        assert len(frame) > p.MAX_REQUEST_FRAME and 0 not in frame
        assert (S.BAD_FRAME if ref_ends_inside_block(frame) else S.TOO_LONG) is want
        for cut in (None, 1, 200, 259, len(frame)):
            assert status_of(m, frame, cut) is want
    assert m.errors == {S.BAD_FRAME: 15, S.TOO_LONG: 10}
    assert m.state is p.State.IDLE and m.values == p.config_defaults(m.registers)
    assert one(m, C.STATUS).status is S.OK  # back in step


@settings(max_examples=200, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.lists(st.integers(1, 255), min_size=200, max_size=400).map(bytes),
                 st.binary(min_size=196, max_size=396).map(cobs.encode),
                 st.binary(min_size=196, max_size=396).map(
                     lambda b: cobs.encode(b)[:-1])),
       st.integers(0, 401))
def test_the_reply_status_of_a_frame_of_200_to_400_bytes_is_decode_frames(frame, cut):
    """decode_frame on the whole frame is the reference for the order of the checks."""
    if not 200 <= len(frame) <= 400 or 0 in frame:
        return
    try:
        p.decode_frame(frame, max_body=p.MAX_REQUEST_BODY)
        return  # a well-formed request (CRC chance 1 in 65536): not this test's subject
    except p.ProtocolError as e:
        want = e.status
    assert status_of(DeviceModel(geometry=SMALL), frame, cut) is want


def test_the_imu_baud_register_takes_only_the_builds_bauds():
    """With the IMU bauds of a 921.6 kHz build (115200, 230400), WRITE_CONFIG of
    IMU_BAUD = 460800 is refused OUT_OF_RANGE (pair index 0) and changes nothing; 115200
    is taken. The default model takes every baud of IMU_BAUDS."""
    m = DeviceModel(geometry=SMALL, imu_baud=230400, imu_bauds=(115200, 230400))
    reg = next(r for r in m.registers if r.name == "IMU_BAUD")
    assert (reg.choices, reg.lo, reg.hi, reg.reset) == ((115200, 230400), 115200, 230400,
                                                        230400)
    for value, status in [(460800, S.OUT_OF_RANGE), (921600, S.OUT_OF_RANGE),
                          (115200, S.OK), (460800, S.OUT_OF_RANGE)]:
        r = one(m, C.WRITE_CONFIG, 3, p.pack_write_config([(reg.address, value)]))
        assert (r.status, r.data) == (status, b"\x00" if status else b""), value
    assert m.values["IMU_BAUD"] == 115200
    assert m.errors[S.OUT_OF_RANGE] == 3
    full = DeviceModel(geometry=SMALL)
    for value in p.IMU_BAUDS:
        r = one(full, C.WRITE_CONFIG, 3, p.pack_write_config([(reg.address, value)]))
        assert r.status is S.OK and full.values["IMU_BAUD"] == value
