"""The command link: requests from the host's UART in, replies out; the configuration
registers, the recorder's control, the IMU's baud rate and the flash read-out.

::

    rx_bytes -> CobsDecoder -> FrameReceiver (2 slots) -> request FSM
                                                             |
    tx_bytes <- FrameTransmitter (CRC, CobsEncoder) <--------+-- replies, page bytes
    registers -> recorder.header, filter_cycles, imu_timeout, imu_control.baud
    recorder_status, nand_info, imu_status -> IDENTIFY, STATUS, refusals

One request at a time, in arrival order; a second frame waits in the receiver's other
slot. For each request, in the order of docs/protocol.md: the frame's checks (the
receiver: COBS, TOO_LONG, short, CRC; answered with NO_COMMAND, tag 0), the command code
(UNKNOWN_COMMAND), the argument length (BAD_LENGTH, from ``COMMANDS[c].arg_length``),
ERASE_ALL's token (BAD_TOKEN), the state refusals (a table generated from
``protocol.command_state_error`` for every command, state and ``flash_full``), then
WRITE_CONFIG's pairs (BAD_REGISTER / OUT_OF_RANGE with the pair index: every pair is
checked in a first pass over the buffered frame, and only when all pass are they
written, in order, in a second pass) and READ_PAGES' range (BAD_ADDRESS: ``start_row +
count`` against ``blocks * pages_per_block`` from ``nand_info``, multiplied
sequentially). Register checks are generated from each
:class:`~odoscope.host.protocol.Register`'s kind, bounds, choices and f32 rule
(:func:`register_check`). The session header is the registers' ``header_field``
mapping, with the constants ``SessionHeader.pack`` writes
(:func:`odoscope.host.protocol.header_from_registers`).

READ_PAGES: for each page the row goes to ``flash.read_row``; the reply (command, tag,
OK, row) starts when the page's first byte is offered, then the 2112 bytes pass from
``flash.read_data`` straight to the transmitter, whose encoder buffer keeps the line
busy while the next page's row is asked for (as soon as the last byte of the previous
page is taken). No byte within ``read_timeout_us``: before the first byte, a FLASH_ERROR
reply (data: row); inside the page, the reply is ended with an inverted CRC (the host
drops it, BAD_CRC) and the FLASH_ERROR reply follows; the range ends. Stray read-out
bytes outside a page are taken and dropped, so the flash manager is never held.

Ref: docs/protocol.md (framing, commands, statuses, registers, IDENTITY and STATUS),
     generated from odoscope.host.protocol, which this component imports for every
     code, length, layout and register; docs/link.md (this component: structure,
     timing, the register-to-header mapping, error handling).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Const, Module, Mux, Signal, Value
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out

from odoscope.host import format as fmt
from odoscope.host import protocol as proto
from odoscope.host.protocol import Command, State, Status

from .cobs_decoder import CobsDecoder
from .core_interface import MAX_ODOMETERS, check_int
from .frame_receiver import FrameReceiver
from .frame_transmitter import FrameTransmitter
from .imu_interface import ImuControlSignature, ImuStatusSignature
from .nand_interface import ROW_WIDTH, NandInfoSignature
from .recorder import RecorderControlSignature, RecorderStatusSignature
from .storage_interface import FlashAccessSignature

__all__ = ["CommandLink", "register_check"]


def register_check(reg: proto.Register, value: Value) -> Value:
    """A 1-bit value: ``reg.check(v)`` for the 32-bit ``value``, generated from the
    register's declaration (uint: bounds and choices; f32: exponent not all ones, sign
    and zero by ``f32_rule``). A bound every value of ``value``'s width meets (``lo``
    0, ``hi`` the width's maximum) gives no comparison (no always-true term in the
    Verilog)."""
    v = Value.cast(value)
    if reg.kind == "uint":
        ok = Const(1, 1)  # a bound a value of this width always meets is left out
        if reg.lo > 0:
            ok = ok & (v >= reg.lo)
        if reg.hi < (1 << len(v)) - 1:
            ok = ok & (v <= reg.hi)
        if reg.choices:
            member = Const(0, 1)
            for c in reg.choices:
                member = member | (v == c)
            ok = ok & member
        return ok
    finite = v[23:31] != 0xFF
    sign = v[31]
    if reg.f32_rule == "positive":
        return finite & ~sign & (v[:31] != 0)
    if reg.f32_rule == "non_negative":
        return finite & ~sign
    return finite


def _saturate(value, bits: int) -> Value:
    v = Value.cast(value)
    if len(v) <= bits:
        return v
    return Mux(v[bits:] != 0, (1 << bits) - 1, v[:bits])


class CommandLink(wiring.Component):
    """Parameters: ``n_odometers`` (1..16), ``clock_hz`` (0.5 MHz .. 250 MHz),
    ``link_baud`` (this line's rate, reported by IDENTIFY), ``imu_bauds`` (the IMU
    bauds of the build, default all of ``host.protocol.IMU_BAUDS``: the IMU_BAUD
    register's choices, a WRITE_CONFIG of another baud is refused with OUT_OF_RANGE),
    ``imu_baud`` (the IMU_BAUD register's reset, one of ``imu_bauds``), ``firmware_id``
    (u32),
    the core's ``short_width``, ``filter_width``, ``timeout_width``, ``error_width`` and
    the writer's ``max_blocks`` (as the recorder's), ``tx_depth`` (the encoder buffer),
    ``read_timeout_us`` (1..1000000: a page read with no byte for this long has ended
    short).

    Ports: ``rx_bytes`` (``In(stream.Signature(8))``, from the UART receiver),
    ``tx_bytes`` (``Out(stream.Signature(8))``, to the UART transmitter),
    ``link_framing_error``, ``link_overrun`` (in, the receiver's strobes), ``recorder``
    (``Out(RecorderControlSignature)``), ``recorder_status``
    (``In(RecorderStatusSignature)``), ``flash`` (``Out(FlashAccessSignature())``),
    ``nand_info`` (``In(NandInfoSignature())``), ``imu_status``
    (``In(ImuStatusSignature())``), ``imu_control`` (``Out(ImuControlSignature())``:
    ``baud`` is the IMU_BAUD register, ``configure`` strobes when a WRITE_CONFIG wrote
    it).
    """

    def __init__(self, n_odometers: int = 3, *, clock_hz: int = 50_000_000,
                 link_baud: int = 921600, imu_baud: int = 460800,
                 imu_bauds: tuple[int, ...] = proto.IMU_BAUDS, firmware_id: int = 0,
                 short_width: int = 20,
                 filter_width: int = 8, timeout_width: int = 24, error_width: int = 16,
                 max_blocks: int = 4096, tx_depth: int = 256,
                 read_timeout_us: int = 1000) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.clock_hz = check_int("clock_hz", clock_hz, 500_000, 250_000_000)
        self.link_baud = check_int("link_baud", link_baud, 1, 2**32 - 1)
        self.firmware_id = check_int("firmware_id", firmware_id, 0, 2**32 - 1)
        self.read_timeout_us = check_int("read_timeout_us", read_timeout_us, 1, 1_000_000)
        self.regs = proto.register_map(n_odometers, short_width=short_width,
                                       filter_width=filter_width,
                                       timeout_width=timeout_width, imu_baud=imu_baud,
                                       imu_bauds=imu_bauds)
        self.by_name = {r.name: r for r in self.regs}
        self.decoder = CobsDecoder(proto.MAX_REQUEST_BODY)
        self.receiver = FrameReceiver(proto.MAX_REQUEST_BODY)
        self.transmitter = FrameTransmitter(tx_depth)
        super().__init__({
            "rx_bytes": In(stream.Signature(8)),
            "tx_bytes": Out(stream.Signature(8)),
            "link_framing_error": In(1),
            "link_overrun": In(1),
            "recorder": Out(RecorderControlSignature(filter_width=filter_width,
                                                     timeout_width=timeout_width)),
            "recorder_status": In(RecorderStatusSignature(
                n_odometers, error_width=error_width, max_blocks=max_blocks)),
            "flash": Out(FlashAccessSignature()),
            "nand_info": In(NandInfoSignature()),
            "imu_status": In(ImuStatusSignature()),
            "imu_control": Out(ImuControlSignature()),
        })

    # ------------------------------------------------------------------ helpers

    def _header(self, m: Module, values: list[Signal]) -> None:
        """``recorder.header`` from the registers, as header_from_registers +
        SessionHeader.pack (session_id 0: the writer puts the header page's row)."""
        h = self.recorder.header
        n = self.n_odometers
        rs = fmt.record_layout(n).size
        consts = {
            "magic": fmt.SESSION_MAGIC, "format_version": fmt.FORMAT_VERSION,
            "header_size": fmt.SESSION_HEADER.size, "session_id": 0,
            "firmware_id": self.firmware_id, "clock_hz": self.clock_hz,
            "n_odometers": n, "record_size": rs, "records_per_page": fmt.records_per_page(rs),
        }
        filled = set()
        for name, value in consts.items():
            m.d.comb += getattr(h, name).eq(value)
            filled.add(name)
        for r in self.regs:
            if r.header_field is None:
                continue
            target = getattr(h, r.header_field)
            if r.header_index is not None:
                target = target[r.header_index]
            m.d.comb += target.eq(values[r.address])
            filled.add(r.header_field)
        # unfilled fields (reserved, calibration beyond n) stay 0
        for f in fmt.SESSION_HEADER.fields:
            if f.name not in filled and not f.name.startswith("reserved"):
                raise ValueError(f"session header field {f.name} has no source")

    def _state(self, m: Module) -> Signal:
        st = self.recorder_status
        sto = st.storage
        state = Signal(range(max(State) + 1))
        with m.If(sto.failed | st.nand_failed):
            m.d.comb += state.eq(State.FAILED)
        with m.Elif(~sto.ready):
            m.d.comb += state.eq(State.STARTING)
        with m.Elif(sto.erasing):
            m.d.comb += state.eq(State.ERASING)
        with m.Elif(st.core.armed):
            m.d.comb += state.eq(State.LOGGING)
        with m.Elif(sto.session | st.core.busy):
            m.d.comb += state.eq(State.FINISHING)
        with m.Else():
            m.d.comb += state.eq(State.IDLE)
        return state

    def _counter(self, m: Module, bits: int, inc) -> Signal:
        c = Signal(bits, name=None)
        with m.If(inc & (c != (1 << bits) - 1)):
            m.d.sync += c.eq(c + 1)
        return c

    # ------------------------------------------------------------------ elaborate

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.decoder = dec = self.decoder
        m.submodules.receiver = rx = self.receiver
        m.submodules.transmitter = tx = self.transmitter
        wiring.connect(m, wiring.flipped(self.rx_bytes), dec.data)
        wiring.connect(m, dec.frames, rx.frames)
        wiring.connect(m, tx.bytes, wiring.flipped(self.tx_bytes))

        regs = self.regs
        st = self.recorder_status
        sto = st.storage
        info = self.nand_info
        imu = self.imu_status

        # ---- configuration registers and what they drive
        values = [Signal(32, init=r.reset, name=f"reg_{r.name.lower()}") for r in regs]
        reg = {r.name: values[r.address] for r in regs}
        self._header(m, values)
        m.d.comb += [
            self.recorder.filter_cycles.eq(reg["FILTER_CYCLES"]),
            self.recorder.imu_timeout.eq(reg["IMU_TIMEOUT"]),
            self.imu_control.baud.eq(reg["IMU_BAUD"]),
        ]

        state = self._state(m)

        # ---- counters and flags of STATUS
        link_errors_inc = Signal()
        link_errors = self._counter(m, 16, link_errors_inc)
        link_framing = self._counter(m, 16, self.link_framing_error)
        link_overruns = self._counter(m, 16, self.link_overrun | rx.dropped)
        tw = len(self.recorder.imu_timeout)
        imu_age = Signal(tw + 1)
        imu_seen = Signal()
        # the same rule as the record builder's IMU_STALE: a sample beat (imu.sample)
        # makes the age 1; stale without one, or when the age is above IMU_TIMEOUT
        with m.If(imu.sample):
            m.d.sync += [imu_age.eq(1), imu_seen.eq(1)]
        with m.Elif(~imu_age[-1]):
            m.d.sync += imu_age.eq(imu_age + 1)
        imu_stale = ~imu_seen | (imu_age > reg["IMU_TIMEOUT"])
        qep_sum = sum(st.core.qep_error_counts[i] for i in range(self.n_odometers))
        flags = Signal(8)
        flag_src = {
            proto.StatusFlag.FLASH_FULL: sto.flash_full,
            proto.StatusFlag.SESSION_FLASH_FULL: sto.session_flash_full,
            proto.StatusFlag.IMU_CONFIGURED: imu.configured,
            proto.StatusFlag.IMU_NO_ANSWER: imu.no_answer,
            proto.StatusFlag.IMU_STALE: imu_stale,
            proto.StatusFlag.QEP_ERROR: st.core.qep_error_flags.any(),
            proto.StatusFlag.HEADER_WRITTEN: sto.header_written,
        }
        for flag in proto.StatusFlag:
            m.d.comb += flags[flag.value.bit_length() - 1].eq(flag_src[flag])

        nand_ready = Mux(sto.failed | st.nand_failed, proto.NandReady.FAILED,
                         Mux(sto.ready, proto.NandReady.READY, proto.NandReady.SCANNING))
        identity_src = {
            "magic": proto.IDENTITY_MAGIC, "protocol_version": proto.PROTOCOL_VERSION,
            "format_version": fmt.FORMAT_VERSION, "firmware_id": self.firmware_id,
            "clock_hz": self.clock_hz, "n_odometers": self.n_odometers,
            "nand_ready": nand_ready, "timing_mode": info.timing_mode,
            "manufacturer_id": info.manufacturer_id, "device_id": info.device_id,
            "page_size": info.page_size, "spare_size": info.spare_size,
            "pages_per_block": info.pages_per_block, "blocks": info.blocks,
            "link_baud": self.link_baud, "imu_baud": imu.baud,
        }
        status_src = {
            "state": state, "flags": flags, "session_id": sto.session_id,
            "samples": st.core.sample_count, "records": st.core.records_written,
            "overflows": st.core.overflow_count, "lost_records": sto.lost_records,
            "data_pages": sto.data_pages, "pages_written": sto.pages_written,
            "append_row": sto.append_row, "bad_blocks": sto.bad_blocks,
            "program_failures": sto.program_failures, "erase_failures": sto.erase_failures,
            "corrected_bits": sto.corrected_bits,
            "uncorrectable_sectors": sto.uncorrectable_sectors, "qep_errors": qep_sum,
            "imu_messages": imu.samples, "imu_bad_checksum": imu.bad_checksum,
            "imu_framing_errors": imu.framing_errors, "imu_overruns": imu.overruns,
            "imu_unknown": imu.unknown, "imu_truncated": imu.truncated,
            "imu_oversized": imu.oversized,
            "link_errors": link_errors, "link_framing_errors": link_framing,
            "link_overruns": link_overruns,
        }

        def layout_fields(layout, src):
            out = []
            for f in layout.fields:
                if f.name in src:
                    value = src[f.name]
                elif f.name.startswith("reserved"):
                    value = 0
                else:
                    raise ValueError(f"{layout.name} field {f.name} has no source")
                assert f.count == 1 and f.size <= 4
                out.append((f.size, _saturate(value, 8 * f.size)))
            return out

        # ---- the request being handled
        cmd = Signal(8)
        tag = Signal(8)
        length = Signal(range(proto.MAX_REQUEST_BODY + 1))  # content bytes
        nargs = Signal(range(proto.MAX_REQUEST_BODY + 1))
        args = Signal(64)  # the first 8 argument bytes
        m.d.comb += nargs.eq(length - 2)
        req = rx.request

        # reply
        r_cmd = Signal(8)
        r_status = Signal(8)
        kinds = ["none", "index", "row", "identity", "config", "status"]
        r_kind = Signal(range(len(kinds)))
        KIND = {k: i for i, k in enumerate(kinds)}
        r_index = Signal(8)
        row = Signal(ROW_WIDTH)
        senders = {
            "none": [],
            "index": [(1, r_index)],
            "row": [(4, row)],
            "identity": layout_fields(proto.IDENTITY, identity_src),
            "config": [(4, v) for v in values],
            "status": layout_fields(proto.STATUS, status_src),
        }
        k = Signal(16)  # byte of the reply (header: 0..2; then data)
        hold = Signal(32)
        content = tx.content

        def reply(status, kind="none", *, command=None):
            """Send a reply: ``cmd | REPLY_FLAG`` (or ``command``), the tag, ``status``,
            then the data of ``kind``."""
            m.d.sync += [r_status.eq(status), r_kind.eq(KIND[kind]), k.eq(0),
                         r_cmd.eq(cmd | proto.REPLY_FLAG if command is None else command)]
            m.next = "REPLY"

        # WRITE_CONFIG
        w_addr = Signal(8)  # read pointer into the frame
        w_byte = Signal(range(5))  # byte of the pair being read
        w_index = Signal(8)
        w_reg = Signal(8)
        w_value = Signal(32)
        w_apply = Signal()  # second pass
        w_imu = Signal()  # the IMU_BAUD register was written
        full_value = Signal(32)
        m.d.comb += full_value.eq(Cat(w_value[:24], rx.read_data))
        w_ok = Signal()
        w_known = Signal()
        with m.Switch(w_reg):
            for r in regs:
                with m.Case(r.address):
                    m.d.comb += [w_known.eq(1), w_ok.eq(register_check(r, full_value))]

        # READ_PAGES
        start_row = args[:32]
        count = args[32:64]
        pages = Signal(48)
        mul_bit = Signal(range(17))
        remaining = Signal(range(proto.MAX_READ_PAGES + 1))
        in_page = Signal(range(fmt.PAGE_SIZE + 1))
        timeout_clocks = self.clock_hz * self.read_timeout_us // 1_000_000
        timer = Signal(range(timeout_clocks + 1))
        erase_wait = Signal(4)

        # the state refusals, generated from the reference
        refusal = Signal(8)
        with m.Switch(cmd):
            for c in Command:
                with m.Case(c):
                    with m.Switch(state):
                        for s in State:
                            with m.Case(s):
                                full = proto.command_state_error(c, s, flash_full=True)
                                not_full = proto.command_state_error(c, s, flash_full=False)
                                m.d.comb += refusal.eq(Mux(
                                    sto.flash_full, Status.OK if full is None else full,
                                    Status.OK if not_full is None else not_full))
        length_ok = Signal()
        with m.Switch(cmd):
            for c in Command:
                al = proto.COMMANDS[c].arg_length
                good = [n for n in range(proto.MAX_REQUEST_ARGS + 1) if al.ok(n)]
                with m.Case(c):
                    with m.Switch(nargs):
                        with m.Case(*good):
                            m.d.comb += length_ok.eq(1)
        known = Signal()
        with m.Switch(cmd):
            with m.Case(*Command):
                m.d.comb += known.eq(1)

        # stray read-out bytes are dropped unless a page is being passed on
        m.d.comb += self.flash.read_data.ready.eq(1)

        with m.FSM():
            with m.State("IDLE"):
                with m.If(req.valid):
                    with m.If(req.payload.status != Status.OK):
                        m.d.comb += req.ready.eq(1)
                        m.d.sync += tag.eq(0)
                        reply(req.payload.status, command=proto.NO_COMMAND)
                    with m.Else():
                        m.d.sync += [length.eq(req.payload.length), k.eq(0), args.eq(0)]
                        m.next = "LOAD"

            # bytes 0..9 of the content: command, tag, the first 8 argument bytes
            with m.State("LOAD"):
                m.d.comb += rx.read_addr.eq(k)
                m.d.sync += k.eq(k + 1)
                with m.Switch(k):
                    with m.Case(1):
                        m.d.sync += cmd.eq(rx.read_data)
                    with m.Case(2):
                        m.d.sync += tag.eq(rx.read_data)
                    for j in range(8):
                        with m.Case(3 + j):
                            m.d.sync += args.word_select(j, 8).eq(rx.read_data)
                with m.If(k == 10):
                    m.next = "CHECK"

            with m.State("CHECK"):
                with m.If(cmd != Command.WRITE_CONFIG):
                    m.d.comb += req.ready.eq(1)  # done with the frame
                with m.If(~known):
                    m.d.comb += req.ready.eq(1)
                    reply(Status.UNKNOWN_COMMAND)
                with m.Elif(~length_ok):
                    m.d.comb += req.ready.eq(1)
                    reply(Status.BAD_LENGTH)
                with m.Elif((cmd == Command.ERASE_ALL) & (args[:32] != proto.ERASE_TOKEN)):
                    reply(Status.BAD_TOKEN)
                with m.Elif(refusal != Status.OK):
                    m.d.comb += req.ready.eq(1)
                    reply(refusal)
                with m.Else():
                    with m.Switch(cmd):
                        with m.Case(Command.IDENTIFY):
                            reply(Status.OK, "identity")
                        with m.Case(Command.READ_CONFIG):
                            reply(Status.OK, "config")
                        with m.Case(Command.STATUS):
                            reply(Status.OK, "status")
                        with m.Case(Command.ARM):
                            with m.If(st.can_arm):
                                m.d.comb += self.recorder.arm.eq(1)
                                reply(Status.OK)
                            with m.Else():
                                reply(Status.BUSY)
                        with m.Case(Command.STOP):
                            m.d.comb += self.recorder.stop.eq(1)
                            reply(Status.OK)
                        with m.Case(Command.ERASE_ALL):
                            m.d.comb += self.flash.erase_all.eq(1)
                            m.d.sync += erase_wait.eq(0)
                            m.next = "ERASE"
                        with m.Case(Command.WRITE_CONFIG):
                            m.d.sync += [w_addr.eq(2), w_byte.eq(0), w_index.eq(0),
                                         w_apply.eq(0), w_imu.eq(0)]
                            m.next = "WC-ADDR"
                        with m.Case(Command.READ_PAGES):
                            m.d.sync += [pages.eq(0), mul_bit.eq(0)]
                            m.next = "MULTIPLY"

            with m.State("ERASE"):
                m.d.sync += erase_wait.eq(erase_wait + 1)
                with m.If(sto.erasing):
                    reply(Status.OK)
                with m.Elif(erase_wait == 15):
                    reply(Status.BUSY)

            # WRITE_CONFIG: each pair's 5 bytes; first pass checks, second writes
            with m.State("WC-ADDR"):
                m.d.comb += rx.read_addr.eq(w_addr)
                m.next = "WC-DATA"
            with m.State("WC-DATA"):
                m.d.comb += rx.read_addr.eq(w_addr)
                m.d.sync += [w_addr.eq(w_addr + 1), w_byte.eq(w_byte + 1)]
                m.next = "WC-ADDR"
                with m.If(w_byte == 0):
                    m.d.sync += w_reg.eq(rx.read_data)
                with m.Elif(w_byte != 4):
                    m.d.sync += w_value.word_select((w_byte - 1)[:2], 8).eq(rx.read_data)
                with m.Else():
                    m.d.sync += [w_byte.eq(0), w_index.eq(w_index + 1)]
                    pass_done = w_addr + 1 == length
                    with m.If(~w_apply):
                        with m.If(~w_known):
                            m.d.comb += req.ready.eq(1)
                            m.d.sync += r_index.eq(w_index)
                            reply(Status.BAD_REGISTER, "index")
                        with m.Elif(~w_ok):
                            m.d.comb += req.ready.eq(1)
                            m.d.sync += r_index.eq(w_index)
                            reply(Status.OUT_OF_RANGE, "index")
                        with m.Elif(pass_done):
                            m.d.sync += [w_apply.eq(1), w_addr.eq(2), w_index.eq(0)]
                    with m.Else():
                        with m.Switch(w_reg):
                            for r in regs:
                                with m.Case(r.address):
                                    m.d.sync += values[r.address].eq(full_value)
                                    if r.name == "IMU_BAUD":
                                        m.d.sync += w_imu.eq(1)
                        with m.If(pass_done):
                            m.d.comb += req.ready.eq(1)
                            m.next = "WC-DONE"
            with m.State("WC-DONE"):
                m.d.comb += self.imu_control.configure.eq(w_imu)
                reply(Status.OK)

            # READ_PAGES: pages = blocks * pages_per_block, one bit per clock
            with m.State("MULTIPLY"):
                m.d.sync += mul_bit.eq(mul_bit + 1)
                with m.If((mul_bit != 16) & info.pages_per_block.bit_select(mul_bit[:4], 1)):
                    m.d.sync += pages.eq(pages + (info.blocks << mul_bit[:4]))
                with m.If(mul_bit == 16):
                    m.next = "RANGE"
            with m.State("RANGE"):
                limit = Mux(pages > (1 << ROW_WIDTH), 1 << ROW_WIDTH, pages)
                with m.If((count == 0) | (count > proto.MAX_READ_PAGES)
                          | ((start_row + count) > limit)):
                    reply(Status.BAD_ADDRESS)
                with m.Else():
                    m.d.sync += [row.eq(start_row), remaining.eq(count)]
                    m.next = "PAGE-ROW"

            with m.State("PAGE-ROW"):
                m.d.comb += [self.flash.read_row.valid.eq(1),
                             self.flash.read_row.payload.eq(row)]
                with m.If(self.flash.read_row.ready):
                    m.d.sync += timer.eq(0)
                    m.next = "PAGE-WAIT"
            with m.State("PAGE-WAIT"):
                m.d.comb += self.flash.read_data.ready.eq(0)
                m.d.sync += timer.eq(timer + 1)
                with m.If(self.flash.read_data.valid):
                    m.d.sync += k.eq(0)
                    m.next = "PAGE-HEAD"
                with m.Elif(timer == timeout_clocks):
                    reply(Status.FLASH_ERROR, "row")
            with m.State("PAGE-HEAD"):
                m.d.comb += self.flash.read_data.ready.eq(0)
                head = Cat(Const(Command.READ_PAGES | proto.REPLY_FLAG, 8), tag,
                           Const(Status.OK, 8), row, Const(0, 32 - ROW_WIDTH))
                m.d.comb += [content.valid.eq(1),
                             content.payload.data.eq(head.word_select(k[:3], 8))]
                with m.If(content.ready):
                    m.d.sync += k.eq(k + 1)
                    with m.If(k == 6):
                        m.d.sync += [in_page.eq(0), timer.eq(0)]
                        m.next = "PAGE-DATA"
            with m.State("PAGE-DATA"):
                rd = self.flash.read_data
                last = in_page == fmt.PAGE_SIZE - 1
                m.d.comb += [
                    content.valid.eq(rd.valid),
                    content.payload.data.eq(rd.payload),
                    content.payload.last.eq(last),
                    rd.ready.eq(content.ready),
                ]
                with m.If(rd.valid):
                    m.d.sync += timer.eq(0)
                with m.Else():
                    m.d.sync += timer.eq(timer + 1)
                with m.If(rd.valid & content.ready):
                    m.d.sync += in_page.eq(in_page + 1)
                    with m.If(last):
                        m.d.sync += [row.eq(row + 1), remaining.eq(remaining - 1)]
                        with m.If(remaining == 1):
                            m.next = "IDLE"
                        with m.Else():
                            m.next = "PAGE-ROW"
                with m.Elif(~rd.valid & (timer == timeout_clocks)):
                    m.next = "PAGE-ABORT"
            with m.State("PAGE-ABORT"):
                m.d.comb += [content.valid.eq(1), content.payload.data.eq(0),
                             content.payload.last.eq(1), content.payload.abort.eq(1)]
                with m.If(content.ready):
                    reply(Status.FLASH_ERROR, "row")

            # a reply: command, tag, status, then the data of its kind
            with m.State("REPLY"):
                total = Signal(16)
                with m.Switch(r_kind):
                    for kind, fields in senders.items():
                        with m.Case(KIND[kind]):
                            m.d.comb += total.eq(3 + sum(n for n, _ in fields))
                byte = Signal(8)
                next_hold = Signal(32)
                m.d.comb += [byte.eq(hold[:8]), next_hold.eq(hold >> 8)]
                with m.Switch(k):
                    with m.Case(0):
                        m.d.comb += byte.eq(r_cmd)
                    with m.Case(1):
                        m.d.comb += byte.eq(tag)
                    with m.Case(2):
                        m.d.comb += byte.eq(r_status)
                with m.Switch(r_kind):
                    for kind, fields in senders.items():
                        with m.Case(KIND[kind]):
                            offset = 3
                            with m.Switch(k):
                                for size, value in fields:
                                    with m.Case(offset):
                                        v32 = Signal(32)
                                        m.d.comb += [v32.eq(value), byte.eq(v32[:8]),
                                                     next_hold.eq(v32 >> 8)]
                                    offset += size
                m.d.comb += [content.valid.eq(1), content.payload.data.eq(byte),
                             content.payload.last.eq(k == total - 1)]
                with m.If(content.ready):
                    m.d.sync += [k.eq(k + 1), hold.eq(next_hold)]
                    with m.If(k == 0):
                        m.d.comb += link_errors_inc.eq(r_status != Status.OK)
                    with m.If(k == total - 1):
                        m.next = "IDLE"
        return m
