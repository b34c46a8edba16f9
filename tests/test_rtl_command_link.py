"""CommandLink in amaranth.sim, spoken to with odoscope.host.protocol (encode_request,
FrameSplitter, decode_frame, parse_reply) and checked against its references
(ProtocolError.reply for every framing and length error, command_state_error for the
refusals, check_write_config for WRITE_CONFIG, header_from_registers for the header ARM
gives, pack(IDENTITY / STATUS) for the replies, Register.check for every range check).
The recorder, the flash read-out and the UART are small Python models run clock by
clock: a page source gives each row's bytes after a latency (short pages on request),
the UART takes a byte every ``byte_clocks`` clocks."""

import random

import pytest
from amaranth.sim import Simulator
from cobs import cobs
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from odoscope.host import format as fmt
from odoscope.host import protocol as p
from odoscope.host.protocol import Command, State, Status
from odoscope.rtl.command_link import CommandLink, register_check

CLOCK = 50_000_000
FIRMWARE = 0x1234ABCD
GEOMETRY = {"page_size": 2048, "spare_size": 64, "pages_per_block": 4, "blocks": 6,
            "timing_mode": 2, "manufacturer_id": 0x2C, "device_id": 0xDC}
PAGES = GEOMETRY["pages_per_block"] * GEOMETRY["blocks"]


def page_bytes(row: int) -> bytes:
    rng = random.Random(row)
    return bytes(rng.choice([0, 0xFF, rng.randrange(256)]) for _ in range(fmt.PAGE_SIZE))


class World:
    """The link and its surroundings, advanced one clock at a time by :meth:`step`."""

    def __init__(self, n=3, *, byte_clocks=1, gap=2, latency=20, short=None,
                 react=True, error_width=32, **kw):
        self.dut = CommandLink(n, clock_hz=CLOCK, link_baud=921600, firmware_id=FIRMWARE,
                               error_width=error_width, read_timeout_us=4, **kw)
        self.regs = self.dut.regs
        self.byte_clocks = byte_clocks
        self.gap = gap
        self.latency = latency
        self.short = dict(short or {})  # row -> bytes the read gives
        self.react = react  # the recorder model follows arm, stop and erase
        self.to_send = bytearray()
        self.wait = 0
        self.received = bytearray()
        self.splitter = p.FrameSplitter()
        self.frames = []
        self.clock = 0
        self.uart_wait = 0
        self.tx_log = []  # clocks a byte left
        self.ready_idle = []  # clocks the UART was ready and no byte was offered
        self.rows = []  # rows asked for
        self.page = None  # (bytes to give, position, clock they start)
        self.rec = {"armed": 0, "session": 0, "erasing": 0, "finish": 0, "erase": 0}
        self.headers = []
        self.strobes = {"arm": 0, "stop": 0, "erase_all": 0, "configure": 0}
        d = self.dut
        self.strobe_signals = [("arm", d.recorder.arm), ("stop", d.recorder.stop),
                               ("erase_all", d.flash.erase_all),
                               ("configure", d.imu_control.configure)]
        self.last = {}

    def set_status(self, ctx, **fields):
        """Set recorder_status members by dotted name (``storage.ready``)."""
        for name, value in fields.items():
            obj = self.dut.recorder_status
            for part in name.split("."):
                obj = getattr(obj, part) if not part.isdigit() else obj[int(part)]
            self._set(ctx, obj, value)

    async def start(self, ctx, **status):
        d = self.dut
        for name, value in GEOMETRY.items():
            ctx.set(getattr(d.nand_info, name), value)
        ctx.set(d.nand_info.ready, 1)
        ctx.set(d.recorder_status.nand_ready, 1)
        self._set(ctx, d.recorder_status.storage.ready, 1)
        self._set(ctx, d.recorder_status.can_arm, 1)
        self.set_status(ctx, **status)

    async def step(self, ctx):
        d = self.dut
        # host -> link
        if self.to_send and self.wait == 0:
            self._set(ctx, d.rx_bytes.valid, 1)
            self._set(ctx, d.rx_bytes.payload, self.to_send[0])
            if ctx.get(d.rx_bytes.ready):
                del self.to_send[0]
                self.wait = self.gap
        else:
            self._set(ctx, d.rx_bytes.valid, 0)
            self.wait = max(0, self.wait - 1)
        # link -> UART
        ready = self.uart_wait == 0
        self._set(ctx, d.tx_bytes.ready, ready)
        if ready and ctx.get(d.tx_bytes.valid):
            self.received.append(ctx.get(d.tx_bytes.payload))
            self.frames += self.splitter.feed(self.received[-1:])
            self.tx_log.append(self.clock)
            self.uart_wait = self.byte_clocks - 1
        else:
            if ready:
                self.ready_idle.append(self.clock)
            self.uart_wait = max(0, self.uart_wait - 1)
        # flash read-out
        fl = d.flash
        self._set(ctx, fl.read_row.ready, self.page is None)
        if self.page is None and ctx.get(fl.read_row.valid):
            row = ctx.get(fl.read_row.payload)
            self.rows.append(row)
            data = page_bytes(row)[: self.short.get(row, fmt.PAGE_SIZE)]
            self.page = [data, 0, self.clock + self.latency]
        valid = False
        if self.page is not None:
            data, pos, at = self.page
            if pos >= len(data):
                self.page = None  # the read is over (short or whole)
            elif self.clock >= at:
                valid = True
                self._set(ctx, fl.read_data.payload, data[pos])
        self._set(ctx, fl.read_data.valid, valid)
        if valid and ctx.get(fl.read_data.ready):
            self.page[1] += 1
        # recorder: the strobes of this clock act from the next one
        seen = [name for name, sig in self.strobe_signals if ctx.get(sig)]
        await ctx.tick()
        self.clock += 1
        for name in seen:
            self.strobes[name] += 1
            if self.react:
                self.recorder_strobe(ctx, name)
            elif name == "erase_all":
                self._set(ctx, self.dut.recorder_status.storage.erasing, 1)
        if self.react:
            self.recorder_clock(ctx)

    def _set(self, ctx, sig, value):
        """ctx.set only when the value changes (a set costs a settle)."""
        key = id(sig)
        if self.last.get(key) != value:
            self.last[key] = value
            ctx.set(sig, value)

    def recorder_strobe(self, ctx, name):
        r = self.rec
        st = self.dut.recorder_status
        if name == "arm" and ctx.get(st.can_arm):
            self.headers.append(ctx.get(self.dut.recorder.header.as_value()))
            r["armed"], r["session"] = 1, 1
        elif name == "stop" and r["armed"]:
            r["armed"], r["finish"] = 0, 1000
        elif name == "erase_all" and not r["session"]:
            r["erasing"], r["erase"] = 1, 200

    def recorder_clock(self, ctx):
        r = self.rec
        st = self.dut.recorder_status
        if r["finish"]:
            r["finish"] -= 1
            if r["finish"] == 0:
                r["session"] = 0
        if r["erase"]:
            r["erase"] -= 1
            if r["erase"] == 0:
                r["erasing"] = 0
        self._set(ctx, st.core.armed, r["armed"])
        self._set(ctx, st.storage.session, r["session"])
        self._set(ctx, st.storage.erasing, r["erasing"])
        self._set(ctx, st.can_arm, int(not (r["armed"] or r["session"] or r["erasing"])))

    async def send(self, ctx, frame: bytes, replies: int = 1, limit: int = 200_000):
        """Send ``frame`` (wire bytes) and run until ``replies`` more frames came back;
        returns their wire bytes (each with its delimiter)."""
        first = len(self.frames)
        self.to_send += frame
        while len(self.frames) < first + replies:
            await self.step(ctx)
            limit -= 1
            assert limit > 0, "no reply"
        return [f + b"\x00" for f in self.frames[first:]]

    async def request(self, ctx, command, tag=0, args=b"", replies=1):
        """A request; returns its replies as protocol.Reply."""
        out = await self.send(ctx, p.encode_request(command, tag, args), replies)
        return [p.parse_reply(p.decode_frame(f[:-1])) for f in out]

    async def idle(self, ctx, clocks):
        for _ in range(clocks):
            await self.step(ctx)

    async def settle(self, ctx, quiet=40, limit=500_000):
        """Run until every byte is sent and the link has been idle for ``quiet`` clocks
        (transmitter empty, no request waiting)."""
        d = self.dut
        n = 0
        while n < quiet:
            await self.step(ctx)
            busy = (self.to_send or not ctx.get(d.transmitter.idle)
                    or ctx.get(d.receiver.request.valid))
            n = 0 if busy else n + 1
            limit -= 1
            assert limit > 0, "the link does not settle"

    def run(self, body):
        sim = Simulator(self.dut)
        sim.add_clock(1 / CLOCK)

        async def tb(ctx):
            await self.start(ctx)
            await body(ctx)

        sim.add_testbench(tb)
        sim.run()


def config_data(values):
    return b"".join(v.to_bytes(4, "little") for v in values)


# ---------------------------------------------------------------- register checks


def test_register_check_is_register_check():
    """register_check() against Register.check on edges and random values, for maps
    of several core parameters."""
    from amaranth.hdl import Module, Signal
    maps = [p.register_map(3), p.register_map(1, short_width=4, filter_width=2,
                                               timeout_width=5),
            p.register_map(16, short_width=32, filter_width=16, timeout_width=32)]
    rng = random.Random(5)
    edge = [0, 1, 2, 0x7F800000, 0xFF800000, 0x7FC00000, 0x80000000, 0x00000001,
            0x80000001, 0x7F7FFFFF, 0xFF7FFFFF, 0x7F800001, 0xFFFFFFFF, 2**31 - 1]
    for regs in maps:
        m = Module()
        v = Signal(32)
        outs = [Signal(name=f"ok_{r.name}") for r in regs]
        m.d.comb += [o.eq(register_check(r, v)) for o, r in zip(outs, regs, strict=True)]
        values = set(edge)
        for r in regs:
            values |= {r.lo, r.hi, r.lo - 1 & 0xFFFFFFFF, r.hi + 1 & 0xFFFFFFFF, r.reset,
                       *r.choices, *(c + 1 for c in r.choices)}
        values |= {rng.getrandbits(32) for _ in range(300)}
        values |= {rng.getrandbits(1) << 31 | 0xFF << 23 | rng.getrandbits(23)
                   for _ in range(50)}

        async def tb(ctx, regs=regs, outs=outs, v=v, values=values):
            for value in sorted(values):
                ctx.set(v, value)
                for r, o in zip(regs, outs, strict=True):
                    assert ctx.get(o) == r.check(value), (r.name, hex(value))

        sim = Simulator(m)
        sim.add_testbench(tb)
        sim.run()


def test_register_check_has_no_always_true_bound():
    """No ``v >= 0`` for a register whose ``lo`` is 0 and no ``v <= 2**32-1`` (Verilator
    -Wall's UNSIGNED / CMPCONST warnings): a comparison only for a bound some value of
    the width can fail."""
    from amaranth.hdl import Signal
    regs = [*p.register_map(3), p.Register("WIDE", 99, "uint", 1, 2**32 - 1, 1, doc="")]
    for r in (r for r in regs if r.kind == "uint"):
        text = repr(register_check(r, Signal(32, name="v")))
        assert ("(>= (sig v)" in text) == (r.lo > 0), (r.name, text)
        assert ("(<= (sig v)" in text) == (r.hi < 2**32 - 1), (r.name, text)


# ---------------------------------------------------------------- commands


def test_identify_read_config_status():
    w = World()
    d = w.dut
    imu = {"messages": 200000, "samples": 123456, "bad_checksum": 7, "framing_errors": 8,
           "overruns": 9, "unknown": 10, "truncated": 11, "oversized": 12, "configured": 1,
           "baud": 230400}
    storage = {"session_id": 0x0400, "data_pages": 77, "lost_records": 5,
               "pages_written": 1000, "append_row": 0x12345, "bad_blocks": 3,
               "program_failures": 2, "erase_failures": 1, "header_written": 1,
               "flash_full": 1, "session_flash_full": 0, "corrected_bits": 0x89ABCDEF,
               "uncorrectable_sectors": 0x10203}
    core = {"sample_count": 0xDEADBEEF, "records_written": 4000, "overflow_count": 12,
            "qep_error_flags": 0b010}

    async def body(ctx):
        for name, value in imu.items():
            ctx.set(getattr(d.imu_status, name), value)
        for name, value in storage.items():
            ctx.set(getattr(d.recorder_status.storage, name), value)
        for name, value in core.items():
            ctx.set(getattr(d.recorder_status.core, name), value)
        for i, c in enumerate([2**32 - 1, 5, 2**32 - 1]):  # the sum saturates
            ctx.set(d.recorder_status.core.qep_error_counts[i], c)
        ctx.set(d.link_framing_error, 1)
        ctx.set(d.imu_status.sample, 1)  # a sample beat: not stale
        await w.step(ctx)
        ctx.set(d.link_framing_error, 0)
        ctx.set(d.imu_status.sample, 0)
        (r,) = await w.request(ctx, Command.IDENTIFY, 3)
        assert (r.command, r.tag, r.status) == (Command.IDENTIFY, 3, Status.OK)
        assert r.data == p.pack(p.IDENTITY, {
            "magic": p.IDENTITY_MAGIC, "protocol_version": p.PROTOCOL_VERSION,
            "format_version": fmt.FORMAT_VERSION, "firmware_id": FIRMWARE,
            "clock_hz": CLOCK, "n_odometers": 3, "nand_ready": p.NandReady.READY,
            **GEOMETRY, "link_baud": 921600, "imu_baud": 230400})  # the IMU's, not the register's
        (r,) = await w.request(ctx, Command.READ_CONFIG, 4)
        assert r.data == config_data(p.config_defaults(w.regs).values())
        # one error frame first: link_errors 1
        crc = p.crc16(b"\x06\x09") ^ 1
        out = await w.send(ctx, cobs.encode(b"\x06\x09" + crc.to_bytes(2, "little")) + b"\x00")
        assert out[0] == p.ProtocolError(Status.BAD_CRC, "").reply()
        (r,) = await w.request(ctx, Command.STATUS, 5)
        # a sample arrived within IMU_TIMEOUT: not stale; imu_messages counts samples
        flags = (p.StatusFlag.FLASH_FULL | p.StatusFlag.IMU_CONFIGURED | p.StatusFlag.QEP_ERROR
                 | p.StatusFlag.HEADER_WRITTEN)
        assert p.unpack(p.STATUS, r.data) == p.unpack(p.STATUS, p.pack(p.STATUS, {
            "state": State.IDLE, "flags": flags, "session_id": 0x0400,
            "samples": 0xDEADBEEF, "records": 4000, "overflows": 12, "lost_records": 5,
            "data_pages": 77, "pages_written": 1000, "append_row": 0x12345, "bad_blocks": 3,
            "program_failures": 2, "erase_failures": 1, "corrected_bits": 0x89ABCDEF,
            "uncorrectable_sectors": 0x10203, "qep_errors": 2**32 - 1,
            "imu_messages": 123456, "imu_bad_checksum": 7, "imu_framing_errors": 8,
            "imu_overruns": 9, "imu_unknown": 10, "imu_truncated": 11, "imu_oversized": 12,
            "link_errors": 1, "link_framing_errors": 1}))
        # a fresh IMU sample: not stale until IMU_TIMEOUT (set to 50 clocks) has passed
        (r,) = await w.request(ctx, Command.WRITE_CONFIG, 6,
                               p.pack_write_config([(3, 50)]))
        assert r.status == Status.OK
        await w.idle(ctx, 60)
        ctx.set(d.imu_status.messages, 200001)  # an acknowledgement is no sample
        ctx.set(d.imu_status.samples, 123456)
        (r,) = await w.request(ctx, Command.STATUS, 7)
        assert p.unpack(p.STATUS, r.data)["flags"] & p.StatusFlag.IMU_STALE
        ctx.set(d.imu_status.sample, 1)
        await w.step(ctx)
        ctx.set(d.imu_status.sample, 0)
        (r,) = await w.request(ctx, Command.STATUS, 7)
        assert not p.unpack(p.STATUS, r.data)["flags"] & p.StatusFlag.IMU_STALE
        await w.idle(ctx, 60)
        (r,) = await w.request(ctx, Command.STATUS, 8)
        assert p.unpack(p.STATUS, r.data)["flags"] & p.StatusFlag.IMU_STALE

    w.run(body)


def test_write_config_header_and_outputs():
    w = World()
    d = w.dut
    regs = w.regs
    by = {r.name: r for r in regs}
    writes = [("SAMPLING_DISTANCE", 1234), ("ENABLE_MASK", 0b101), ("FILTER_CYCLES", 7),
              ("IMU_TIMEOUT", 99999), ("IMU_BAUD", 115200),
              ("ODOMETER_RADIUS", p.f32_bits(0.2)), ("PIPE_OUTER_DIAMETER", 0),
              ("COUNTS_PER_M_1", p.f32_bits(81234.5)), ("ANGLE_DEG_2", 0x80000000),
              ("SAMPLING_DISTANCE", 1500)]  # the later write of a register wins

    async def body(ctx):
        args = p.pack_write_config([(by[n].address, v) for n, v in writes])
        configure = w.strobes["configure"]
        (r,) = await w.request(ctx, Command.WRITE_CONFIG, 1, args)
        assert (r.command, r.tag, r.status, r.data) == (Command.WRITE_CONFIG, 1, Status.OK,
                                                        b"")
        assert w.strobes["configure"] == configure + 1
        values = {**p.config_defaults(regs), **dict(writes)}
        (r,) = await w.request(ctx, Command.READ_CONFIG, 2)
        assert r.data == config_data(values[reg.name] for reg in regs)
        assert ctx.get(d.recorder.filter_cycles) == 7
        assert ctx.get(d.recorder.imu_timeout) == 99999
        assert ctx.get(d.imu_control.baud) == 115200
        (r,) = await w.request(ctx, Command.ARM, 3)
        assert r.status == Status.OK and w.strobes["arm"] == 1
        header = p.header_from_registers(regs, dict(writes), clock_hz=CLOCK,
                                         firmware_id=FIRMWARE)
        assert w.headers[0].to_bytes(fmt.SESSION_HEADER.size, "little") \
            == header.pack().tobytes()
        # while logging: WRITE_CONFIG, ARM, ERASE_ALL refused; STATUS says LOGGING
        for command, a in [(Command.WRITE_CONFIG, p.pack_write_config([(0, 5)])),
                           (Command.ARM, b""),
                           (Command.ERASE_ALL, p.ERASE_TOKEN.to_bytes(4, "little"))]:
            (r,) = await w.request(ctx, command, 4, a)
            assert r.status == Status.BUSY
        (r,) = await w.request(ctx, Command.READ_CONFIG, 2)
        assert r.data == config_data(values[reg.name] for reg in regs)
        (r,) = await w.request(ctx, Command.STATUS, 5)
        assert p.unpack(p.STATUS, r.data)["state"] == State.LOGGING
        (r,) = await w.request(ctx, Command.STOP, 6)
        assert r.status == Status.OK and w.strobes["stop"] == 1
        (r,) = await w.request(ctx, Command.STATUS, 7)
        assert p.unpack(p.STATUS, r.data)["state"] == State.FINISHING
        (r,) = await w.request(ctx, Command.STOP, 8)
        assert r.status == Status.NOT_LOGGING
        await w.idle(ctx, 1000)
        (r,) = await w.request(ctx, Command.ERASE_ALL, 9, b"WIPX")
        assert r.status == Status.BAD_TOKEN and w.strobes["erase_all"] == 0
        (r,) = await w.request(ctx, Command.ERASE_ALL, 9, p.ERASE_TOKEN.to_bytes(4, "little"))
        assert r.status == Status.OK and w.strobes["erase_all"] == 1
        (r,) = await w.request(ctx, Command.STATUS, 10)
        assert p.unpack(p.STATUS, r.data)["state"] == State.ERASING
        (r,) = await w.request(ctx, Command.ARM, 11)
        assert r.status == Status.BUSY and w.strobes["arm"] == 1

    w.run(body)


def test_write_config_is_atomic():
    """A refused write changes nothing; status and index as check_write_config says."""
    w = World()
    regs = w.regs
    rng = random.Random(3)
    cases = [[(0, 10), (2, 1), (4, 115201)],  # last pair out of range
             [(1, 1), (len(regs), 0)],  # unknown register
             [(7, p.f32_bits(1.0)), (5, 0x80000000), (0, 3)],  # radius -0.0
             [(0, 0)],
             [(r.address, rng.getrandbits(32)) for r in regs for _ in range(3)][:50]]

    async def body(ctx):
        (before,) = await w.request(ctx, Command.READ_CONFIG, 1)
        for tag, pairs in enumerate(cases):
            args = p.pack_write_config(pairs)
            with pytest.raises(p.ProtocolError) as e:
                p.check_write_config(regs, args)
            out = await w.send(ctx, p.encode_request(Command.WRITE_CONFIG, tag, args))
            assert out[0] == p.ProtocolError(e.value.status, "", command=Command.WRITE_CONFIG,
                                             tag=tag, data=e.value.data).reply()
            (after,) = await w.request(ctx, Command.READ_CONFIG, 1)
            assert after.data == before.data
        assert w.strobes["configure"] == 0

    w.run(body)


def test_length_and_unknown_command_errors():
    w = World()
    cases = [(c, n) for c in Command for n in (0, 1, 3, 4, 5, 7, 8, 9, 251, 252)
             if not p.COMMANDS[c].arg_length.ok(n)]
    cases = random.Random(1).sample(cases, 24)
    cases += [(code, 0) for code in (0x00, 0x09, 0x7F, 0x80, 0x86, 0xFE, 0xFF)]

    async def body(ctx):
        for tag, (code, n) in enumerate(cases):
            frame = p.encode_request(code, tag, bytes(range(1, n + 1)))
            with pytest.raises(p.ProtocolError) as e:
                p.parse_request(p.decode_frame(frame[:-1]))
            out = await w.send(ctx, frame)
            assert out == [e.value.reply()], (code, n)
        assert w.strobes == {"arm": 0, "stop": 0, "erase_all": 0, "configure": 0}

    w.run(body)


def refusal_world_status(state: State, flash_full: bool):
    s = {"storage.flash_full": int(flash_full)}
    if state is State.STARTING:
        s["storage.ready"] = 0
    elif state is State.FAILED:
        s["storage.failed"] = 1
    elif state is State.ERASING:
        s["storage.erasing"] = 1
    elif state is State.LOGGING:
        s["core.armed"] = 1
    elif state is State.FINISHING:
        s["storage.session"] = 1
    can_arm = state is State.IDLE
    return s, can_arm


@pytest.mark.parametrize("state", list(State))
def test_refusals_by_state(state):
    """Each command in each state (and with a full flash) as command_state_error says;
    a command taken does what it should."""
    w = World(react=False)
    d = w.dut
    token = p.ERASE_TOKEN.to_bytes(4, "little")
    commands = [(Command.WRITE_CONFIG, p.pack_write_config([(2, 9)]), Status.OK),
                (Command.ARM, b"", Status.OK), (Command.STOP, b"", Status.OK),
                (Command.ERASE_ALL, token, Status.OK),
                (Command.READ_PAGES, p.pack(p.READ_PAGES_ARGS, {"start_row": PAGES,
                                                                "count": 1}),
                 Status.BAD_ADDRESS),
                (Command.STATUS, b"", Status.OK)]

    async def body(ctx):
        for flash_full in (False, True):
            status, can_arm = refusal_world_status(state, flash_full)
            w.set_status(ctx, **{"storage.ready": 1, "storage.failed": 0,
                                 "storage.erasing": 0, "core.armed": 0,
                                 "storage.session": 0, "storage.flash_full": 0})
            w.set_status(ctx, **status)
            w._set(ctx, d.recorder_status.can_arm, can_arm)
            for tag, (command, args, taken) in enumerate(commands):
                strobes = dict(w.strobes)
                (r,) = await w.request(ctx, command, tag, args)
                if command is Command.ERASE_ALL:
                    w.set_status(ctx, **{"storage.erasing": int(state is State.ERASING)})
                want = p.command_state_error(command, state, flash_full=flash_full) or taken
                assert (r.command, r.tag, r.status) == (command, tag, want), (command, state)
                done = {k: w.strobes[k] - strobes[k] for k in strobes}
                strobe = {Command.ARM: "arm", Command.STOP: "stop",
                          Command.ERASE_ALL: "erase_all"}.get(command)
                for name, count in done.items():
                    assert count == int(name == strobe and want == Status.OK), (command, name)
            (r,) = await w.request(ctx, Command.STATUS, 99)
            assert p.unpack(p.STATUS, r.data)["state"] == state

    w.run(body)


# ---------------------------------------------------------------- framing


def test_framing_errors_and_empty_frames():
    w = World()
    good = p.encode_request(Command.STATUS, 1)
    bad = [
        good[:2] + bytes([good[2] ^ 4]) + good[3:],  # a flipped bit
        b"\x05\x01\x02\x00",  # truncated COBS block
        p.encode_frame(b"\x06"),  # content of one byte
        b"\x01\x00",  # empty body
        p.encode_frame(bytes([Command.WRITE_CONFIG, 2]) + bytes(300)),  # too long
        b"\xff" + b"\x11" * 600 + b"\x00",  # too long, not COBS
    ]

    async def body(ctx):
        for frame in bad:
            with pytest.raises(p.ProtocolError) as e:
                p.decode_frame(frame[:-1], max_body=p.MAX_REQUEST_BODY)
            out = await w.send(ctx, b"\x00\x00" + frame)
            assert out == [e.value.reply()]
        (r,) = await w.request(ctx, Command.STATUS, 2)
        assert p.unpack(p.STATUS, r.data)["link_errors"] == len(bad)
        assert len(w.frames) == len(bad) + 1

    w.run(body)


garbage = st.lists(st.one_of(st.binary(min_size=1, max_size=30),
                             st.binary(min_size=255, max_size=270),
                             st.just(b"\x00")), max_size=4).map(b"".join)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(garbage, st.integers(0, 8))
def test_garbage_then_a_valid_request(junk, gap):
    """Garbage at any byte rate: every reply is the error the reference gives for one of
    the garbage frames, in order (at a slow rate, every one of them); the request after
    it is answered correctly."""
    stream = junk + b"\x00"
    frames = [f for f in stream.split(b"\x00")[:-1] if f]
    want = []
    for f in frames:
        try:
            content = p.decode_frame(f, max_body=p.MAX_REQUEST_BODY)
        except p.ProtocolError as e:
            want.append(e.reply())
            continue
        try:
            p.parse_request(content)
        except p.ProtocolError as e:
            want.append(e.reply())
            continue
        assume(False)  # garbage that is a valid request
    w = World(gap=gap)

    async def body(ctx):
        w.to_send += stream
        await w.settle(ctx)
        got = [f + b"\x00" for f in w.frames]
        it = iter(want)
        assert all(g in it for g in got)  # a subsequence, in order
        if gap >= 4:
            assert got == want
        (r,) = await w.request(ctx, Command.IDENTIFY, 77)
        assert (r.command, r.tag, r.status) == (Command.IDENTIFY, 77, Status.OK)

    w.run(body)


# ---------------------------------------------------------------- READ_PAGES


def read_args(start, count):
    return p.pack(p.READ_PAGES_ARGS, {"start_row": start, "count": count})


def test_read_pages_and_bad_address():
    w = World(latency=30)

    async def body(ctx):
        replies = await w.request(ctx, Command.READ_PAGES, 5, read_args(PAGES - 3, 3), 3)
        for i, r in enumerate(replies):
            row = PAGES - 3 + i
            assert (r.command, r.tag, r.status) == (Command.READ_PAGES, 5, Status.OK)
            assert r.data == row.to_bytes(4, "little") + page_bytes(row)
        assert w.rows == [PAGES - 3, PAGES - 2, PAGES - 1]
        for start, count in [(0, 0), (PAGES - 1, 2), (PAGES, 1), (0, p.MAX_READ_PAGES + 1),
                             (2**32 - 1, 2), (1, 2**32 - 1)]:
            assert p.read_pages_error(start, count, PAGES) == Status.BAD_ADDRESS
            (r,) = await w.request(ctx, Command.READ_PAGES, 6, read_args(start, count))
            assert (r.status, r.data) == (Status.BAD_ADDRESS, b"")
        assert len(w.rows) == 3

    w.run(body)


def test_read_pages_short_page():
    """A page that ends short: its reply is withdrawn (bad CRC), FLASH_ERROR with its
    row follows and the range ends; a read with no byte at all: FLASH_ERROR alone. Then
    the link answers as before."""
    w = World(latency=10, short={3: 100, 9: 0})

    async def body(ctx):
        out = await w.send(ctx, p.encode_request(Command.READ_PAGES, 1, read_args(1, 5)), 4)
        for row, f in zip((1, 2), out[:2], strict=True):
            assert p.parse_reply(p.decode_frame(f[:-1])).data[4:] == page_bytes(row)
        with pytest.raises(p.ProtocolError) as e:
            p.decode_frame(out[2][:-1])
        assert e.value.status == Status.BAD_CRC
        assert out[3] == p.encode_reply(Command.READ_PAGES, 1, Status.FLASH_ERROR,
                                        (3).to_bytes(4, "little"))
        assert w.rows == [1, 2, 3]
        (r,) = await w.request(ctx, Command.READ_PAGES, 2, read_args(9, 2))
        assert (r.command, r.tag, r.status, r.data) == (Command.READ_PAGES, 2,
                                                        Status.FLASH_ERROR,
                                                        (9).to_bytes(4, "little"))
        assert w.rows == [1, 2, 3, 9]
        (r,) = await w.request(ctx, Command.STATUS, 3)
        assert p.unpack(p.STATUS, r.data)["link_errors"] == 2

    w.run(body)


def test_read_pages_keeps_the_line_busy():
    """Pages back to back at 6 clocks per byte with a 150-clock read latency (25 byte
    times; a real chip's tR is about 3 byte times at 921600 baud): the UART is offered a
    byte whenever it is ready, but for a few clocks per page."""
    byte_clocks, n = 6, 3
    w = World(byte_clocks=byte_clocks, latency=150)

    async def body(ctx):
        replies = await w.request(ctx, Command.READ_PAGES, 1, read_args(4, n), n)
        assert [r.data[:4] for r in replies] == [(4 + i).to_bytes(4, "little")
                                                for i in range(n)]
        log = w.tx_log
        first = len(log) - sum(len(p.encode_reply(Command.READ_PAGES, 1, 0, r.data))
                               for r in replies)
        span = log[-1] - log[first] + byte_clocks
        busy = (len(log) - first) * byte_clocks / span
        idle = sum(log[first] <= c <= log[-1] for c in w.ready_idle)
        print(f"busy {busy:.4f} over {len(log) - first} bytes, UART ready and no byte "
              f"offered in {idle} clocks")
        assert busy >= 0.99
        assert idle <= 0.01 * (len(log) - first)

    w.run(body)


def test_both_slots_full_counts_a_link_overrun():
    """While a page reply is on a slow line, three STATUS requests arrive: two wait in
    the receive slots, the third is dropped; STATUS.link_overruns counts it, and a UART
    overrun strobe adds one."""
    w = World(byte_clocks=4)
    d = w.dut

    async def body(ctx):
        read = p.encode_request(Command.READ_PAGES, 1, p.pack(
            p.READ_PAGES_ARGS, {"start_row": 2, "count": 1}))
        st = [p.encode_request(Command.STATUS, tag) for tag in (11, 12, 13)]
        out = await w.send(ctx, read + b"".join(st), replies=3)
        await w.settle(ctx)
        assert len(w.frames) == 3
        got = [p.parse_reply(p.decode_frame(f[:-1])) for f in out]
        assert [(r.tag, r.status) for r in got] == [(1, Status.OK), (11, Status.OK),
                                                    (12, Status.OK)]
        assert [p.unpack(p.STATUS, r.data)["link_overruns"] for r in got[1:]] == [1, 1]
        ctx.set(d.link_overrun, 1)
        await w.step(ctx)
        ctx.set(d.link_overrun, 0)
        (r,) = await w.request(ctx, Command.STATUS, 14)
        assert p.unpack(p.STATUS, r.data)["link_overruns"] == 2

    w.run(body)


def test_parameters_checked(refused):
    refused(lambda: CommandLink(0), "n_odometers must be an integer in 1..16, not 0")
    refused(lambda: CommandLink(clock_hz=499_999),
            "clock_hz must be an integer in 500000..250000000, not 499999")
    refused(lambda: CommandLink(read_timeout_us=0),
            "read_timeout_us must be an integer in 1..1000000, not 0")
    refused(lambda: CommandLink(firmware_id=-1),
            "firmware_id must be an integer in 0..4294967295, not -1")
    refused(lambda: CommandLink(imu_bauds=(115_200, 230_400)),
            "imu_baud must be one of 115200, 230400, not 460800")
    refused(lambda: CommandLink(imu_bauds=(115_200, 9600), imu_baud=115_200),
            "imu_bauds must be distinct bauds of 115200, 230400, 460800, 921600, "
            "not (115200, 9600)")



def test_imu_baud_choices_of_a_slow_build_match_the_device_model(unused):
    """The build at 921.6 kHz (Top's IMU bauds 115200 and 230400): WRITE_CONFIG of
    IMU_BAUD = 460800 or 921600 is refused OUT_OF_RANGE by the generated range check and
    changes nothing, 115200 is taken (a configure strobe, imu_control.baud follows); every
    reply equals DeviceModel's with the same IMU bauds, byte for byte. A default build
    takes 460800."""
    from odoscope.rtl.top import Top
    from odoscope.sim.device_model import DeviceModel

    bauds = Top(3, clock_hz=921_600, link_baud=230_400, imu_baud=230_400).imu_bauds
    assert bauds == (115_200, 230_400)
    address = {r.name: r.address for r in p.register_map(3)}["IMU_BAUD"]
    writes = [(1, 460_800, Status.OUT_OF_RANGE), (2, 921_600, Status.OUT_OF_RANGE),
              (3, 115_200, Status.OK), (4, 460_800, Status.OUT_OF_RANGE),
              (5, 230_400, Status.OK)]

    def exchange(**kw):
        w = World(**kw)
        model = DeviceModel(3, clock_hz=CLOCK, link_baud=921600, firmware_id=FIRMWARE,
                            **kw)
        d = w.dut
        log = []

        async def body(ctx):
            for tag, value, _ in writes:
                frame = p.encode_request(Command.WRITE_CONFIG, tag,
                                         p.pack_write_config([(address, value)]))
                configure = w.strobes["configure"]
                out = await w.send(ctx, frame)
                await w.settle(ctx)
                status = p.parse_reply(p.decode_frame(out[0][:-1])).status
                log.append((status, w.strobes["configure"] - configure,
                            ctx.get(d.imu_control.baud)))
                assert out[0] == model.feed(frame), (tag, value)
                read = p.encode_request(Command.READ_CONFIG, tag)
                assert (await w.send(ctx, read))[0] == model.feed(read)

        w.run(body)
        return log

    slow = exchange(imu_baud=230_400, imu_bauds=bauds)
    assert slow == [(Status.OUT_OF_RANGE, 0, 230_400), (Status.OUT_OF_RANGE, 0, 230_400),
                    (Status.OK, 1, 115_200), (Status.OUT_OF_RANGE, 0, 115_200),
                    (Status.OK, 1, 230_400)]
    full = exchange()
    assert [s for s, _, _ in full] == [Status.OK] * 5
    assert [b for _, _, b in full] == [v for _, v, _ in writes]
