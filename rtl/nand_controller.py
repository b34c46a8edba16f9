"""NAND controller: ONFI asynchronous start-up, then one command at a time.

Start-up, by itself after reset (WP# low throughout, so the chip cannot be written):

1. wait for R/B# high (power-on), RESET (FFh), wait for R/B# (``reset_timeout_us``);
2. READ ID 00h: manufacturer and device id to ``info``;
3. READ ID 20h: "ONFI" sets ``info.onfi``; anything else: ``info.failed``;
4. READ PARAMETER PAGE (ECh): up to 3 copies are read; a copy counts when its
   signature is "ONFI", its revision names an ONFI version and its CRC-16 (bytes 0-253,
   :func:`odoscope.host.onfi.crc16_onfi`, computed by ``amaranth.lib.crc``) matches
   bytes 254-255. The first good copy gives page size, spare size, pages per block,
   blocks (of LUN 0: a multi-LUN target is used as its first LUN), address cycles and
   the timing modes; no good copy, or a geometry beyond the build's limits
   (``max_*``), gives ``info.failed``;
5. the fastest timing mode that both the chip (parameter page bits, and SET FEATURES
   among its optional commands for any mode but 0) and the build (``max_timing_mode``)
   support: above mode 0, SET FEATURES (EFh, feature 01h, P1 = mode), wait for R/B#
   (tFEAT), then tITC; the controller runs in that mode from then on
   (``info.timing_mode``);
6. WP# high, tWW, ``info.ready``.

A chip that stays busy beyond a limit fails start-up with ``info.timeout``.

Commands (``command.cmd``, accepted while idle once ``info.ready``):

- ERASE: 60h, row cycles, D0h, wait; READ STATUS (70h), ``ok`` = FAIL bit clear.
- PROGRAM: 80h, column and row cycles, tADL, ``length`` bytes from ``wdata``, 10h,
  wait; READ STATUS, ``ok`` = FAIL bit clear.
- READ: 00h, column and row cycles, 30h, wait, tRR, ``length`` bytes to ``rdata``
  (RE# cycles wait while ``rdata`` is not ready).
- STATUS: 70h and the status byte.
- RESET: FFh, wait; the chip is back in mode 0, so the controller is too, and sets the
  start-up's timing mode again with SET FEATURES.

Each command gives one ``result``, after its last ``rdata`` byte was taken. A wait that
reaches its limit (``*_timeout_us``) ends the command with ``ok`` = 0 and
``timeout`` = 1 (and no ``rdata`` bytes for a READ). CE# is low from the first command
latch of a command to its end.

Timing: :mod:`odoscope.rtl.nand_bus_engine` turns every ONFI timing of
:data:`odoscope.host.onfi.TIMING_MODES` into clocks of ``clock_hz`` at elaboration
(rounded up), for each mode the build supports.

Ref: ONFI 1.0 (RESET, READ ID, READ PARAMETER PAGE, SET FEATURES, READ STATUS, BLOCK
     ERASE, PAGE PROGRAM, PAGE READ; parameter page and its CRC).
"""

from __future__ import annotations

from amaranth.hdl import Array, Module, Mux, Signal
from amaranth.lib import crc, wiring
from amaranth.lib.wiring import Out

from odoscope.host import onfi

from .nand_bus_engine import TITC_NS, BusOp, NandBusEngine, WaitKind, bus_timing
from .nand_interface import (
    COLUMN_WIDTH,
    NandCommandSignature,
    NandInfoSignature,
    NandOp,
    NandPins,
)

__all__ = ["ONFI_CRC", "NandController"]

#: The parameter page CRC-16 (same as :func:`odoscope.host.onfi.crc16_onfi`).
ONFI_CRC = crc.Algorithm(crc_width=16, polynomial=0x8005, initial_crc=0x4F4E,
                         reflect_input=False, reflect_output=False, xor_output=0)

_OFFSETS = onfi.PARAMETER_PAGE.offsets()
_SIGNATURE = onfi.READ_ID_20


def _integer(name: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, not {value!r}")
    return value


class NandController(wiring.Component):
    """The ONFI asynchronous NAND controller (see the module docstring).

    Parameters:

    - ``clock_hz``: the clock (0.5 MHz .. 250 MHz); every timing is converted for it.
    - ``max_timing_mode``: the fastest ONFI timing mode the build supports (0..5).
    - ``reset_timeout_us`` (power-on, RESET), ``read_timeout_us`` (PAGE READ, READ
      PARAMETER PAGE, SET FEATURES), ``program_timeout_us``, ``erase_timeout_us``: the
      longest busy time accepted before a command fails with ``timeout``.
    - ``io_delay_ns``: board delay budget of a read (RE# output, IO input, flop setup):
      IO is sampled at least ``tREA + io_delay_ns`` after RE# falls.
    - Geometry limits: ``max_page_size``, ``max_spare_size`` (their sum at most
      65536, the 2-cycle column address), ``max_pages_per_block``, ``max_blocks``,
      ``max_row_cycles`` (1..3); a chip beyond one of them fails start-up.

    Ports: ``pins`` (:class:`NandPins`), ``command`` (:class:`NandCommandSignature`),
    ``info`` (:class:`NandInfoSignature`).
    """

    def __init__(self, clock_hz: int = 50_000_000, max_timing_mode: int = 0, *,
                 reset_timeout_us: int = 250_000, read_timeout_us: int = 100,
                 program_timeout_us: int = 2_000, erase_timeout_us: int = 10_000,
                 io_delay_ns: float = 10, max_page_size: int = 8192,
                 max_spare_size: int = 1024, max_pages_per_block: int = 512,
                 max_blocks: int = 32768, max_row_cycles: int = 3) -> None:
        self.clock_hz = _integer("clock_hz", clock_hz, 500_000, 250_000_000)
        self.max_timing_mode = _integer("max_timing_mode", max_timing_mode, 0,
                                        len(onfi.TIMING_MODES) - 1)
        timeouts = {}
        for name, value in (("reset_timeout_us", reset_timeout_us),
                            ("read_timeout_us", read_timeout_us),
                            ("program_timeout_us", program_timeout_us),
                            ("erase_timeout_us", erase_timeout_us)):
            timeouts[name] = _integer(name, value, 1, 1_000_000)
        if (isinstance(io_delay_ns, bool) or not isinstance(io_delay_ns, int | float)
                or not 0 <= io_delay_ns <= 1000):
            raise ValueError(f"io_delay_ns must be a number in 0..1000, not {io_delay_ns!r}")
        self.max_page_size = _integer("max_page_size", max_page_size, 1, 65535)
        self.max_spare_size = _integer("max_spare_size", max_spare_size, 0, 65535)
        if max_page_size + max_spare_size > 1 << COLUMN_WIDTH:
            raise ValueError(f"max_page_size + max_spare_size must fit the {COLUMN_WIDTH}-bit "
                             f"column address, not {max_page_size + max_spare_size}")
        self.max_pages_per_block = _integer("max_pages_per_block", max_pages_per_block, 1,
                                            65535)
        self.max_blocks = _integer("max_blocks", max_blocks, 1, (1 << 32) - 1)
        self.max_row_cycles = _integer("max_row_cycles", max_row_cycles, 1, 3)
        self.io_delay_ns = io_delay_ns

        def clocks_us(us: int) -> int:
            return onfi.cycles(us * 1000, clock_hz)

        modes = onfi.TIMING_MODES[:max_timing_mode + 1]
        self.timings = tuple(bus_timing(t, clock_hz, io_delay_ns) for t in modes)
        self.wait_limits = {
            WaitKind.RESET: clocks_us(timeouts["reset_timeout_us"]),
            WaitKind.READ: clocks_us(timeouts["read_timeout_us"]),
            WaitKind.PROGRAM: clocks_us(timeouts["program_timeout_us"]),
            WaitKind.ERASE: clocks_us(timeouts["erase_timeout_us"]),
            WaitKind.FEATURE: clocks_us(timeouts["read_timeout_us"]),
            WaitKind.WW: max(onfi.cycles(t.tWW, clock_hz) for t in modes),
            WaitKind.ITC: onfi.cycles(TITC_NS, clock_hz),
        }
        super().__init__({
            "pins": Out(NandPins()),
            "command": Out(NandCommandSignature()),
            "info": Out(NandInfoSignature()),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.engine = eng = NandBusEngine(self.timings, self.wait_limits)
        m.submodules.crc = pcrc = crc.Processor(ONFI_CRC(data_width=8))
        wiring.connect(m, wiring.flipped(self.pins), eng.pins)
        cmd, wdata = self.command.cmd, self.command.wdata
        rdata, result = self.command.rdata, self.command.result
        info, op = self.info, eng.op

        n_modes = len(self.timings)
        mode = Signal(range(n_modes))  # the mode the chip and the engine are in
        sel = Signal(range(n_modes))  # the mode start-up chose
        starting = Signal(init=1)
        wp_n = Signal()
        m.d.comb += [eng.mode.eq(mode), eng.wp_n.eq(wp_n), info.timing_mode.eq(mode)]

        left = Signal(16)  # bus cycles still to issue
        idx = Signal(8)  # bytes received (position in a parameter page copy)
        copy = Signal(2)
        acyc = Signal(3)  # address cycle: 0, 1 column; 2, 3, 4 row
        c_op = Signal(NandOp)
        c_row = Signal(8 * self.max_row_cycles)
        c_col = Signal(COLUMN_WIDTH)
        timed_out = Signal()
        refused = Signal()  # a command whose op is none of NandOp
        status = Signal(8)

        # what the parameter page says (registers as wide as the limits)
        page_size = Signal(range(self.max_page_size + 1))
        spare_size = Signal(range(self.max_spare_size + 1))
        ppb = Signal(range(self.max_pages_per_block + 1))
        blocks = Signal(range(self.max_blocks + 1))
        row_cycles = Signal(4)
        col_cycles = Signal(4)
        modes = Signal(6)
        set_features = Signal()  # SET FEATURES among the optional commands
        big = Signal()  # a field has bits beyond its register
        sig_ok = Signal()
        rev_ok = Signal()
        crc_lo_ok = Signal()
        pp_good = Signal()
        m.d.comb += [
            info.page_size.eq(page_size),
            info.spare_size.eq(spare_size),
            info.pages_per_block.eq(ppb),
            info.blocks.eq(blocks),
            info.row_cycles.eq(row_cycles),
            info.column_cycles.eq(col_cycles),
            info.timing_modes.eq(modes),
        ]

        def bus(kind, byte=0, wait=WaitKind.RESET, valid=1):
            """Present one engine op in this state; the accept condition."""
            m.d.comb += [op.valid.eq(valid), op.payload.op.eq(kind),
                         op.payload.byte.eq(byte), op.payload.wait.eq(wait)]
            return op.valid & op.ready

        def then(nxt, kind, byte=0, wait=WaitKind.RESET, valid=1):
            with m.If(bus(kind, byte, wait, valid)):
                m.next = nxt

        def checked(on_timeout):
            """After a WAIT: go to ``on_timeout`` if it timed out; the 'go on' condition."""
            with m.If(~eng.busy & eng.timeout):
                m.next = on_timeout
            return ~eng.timeout

        def read_bytes(valid=1):
            """Issue DOUT cycles while ``left``; true once every byte is in and taken."""
            with m.If(bus(BusOp.DOUT, valid=valid & (left != 0))):
                m.d.sync += left.eq(left - 1)
            return (left == 0) & ~eng.busy & ~eng.rd.valid

        got = Signal()  # an internal byte arrives in this clock
        byte = eng.rd.payload
        sig_match = byte == Array(_SIGNATURE)[idx[:2]]
        with m.If(got):
            m.d.sync += idx.eq(idx + 1)

        def signature():
            with m.If(idx == 0):
                m.d.sync += sig_ok.eq(sig_match)
            with m.Elif(idx < len(_SIGNATURE)):
                m.d.sync += sig_ok.eq(sig_ok & sig_match)

        def capture(reg, field):
            """Parameter page bytes of ``field`` into ``reg``; higher bits set ``big``."""
            for i in range(onfi.PARAMETER_PAGE.field(field).size):
                lo = 8 * i
                with m.If(idx == _OFFSETS[field] + i):
                    if lo < len(reg):
                        m.d.sync += reg[lo:lo + 8].eq(byte)
                    if lo + 8 > len(reg):
                        m.d.sync += big.eq(big | (byte >> max(len(reg) - lo, 0) != 0))

        def parameter_page():
            m.d.comb += [pcrc.data.eq(byte), pcrc.start.eq(got & (idx == 0)),
                         pcrc.valid.eq(got & (idx < 254) & ~pp_good)]
            with m.If(got & ~pp_good):
                signature()
                with m.If(idx == 0):
                    m.d.sync += big.eq(0)
                capture(page_size, "page_size")
                capture(spare_size, "spare_size")
                capture(ppb, "pages_per_block")
                capture(blocks, "blocks_per_lun")
                with m.Switch(idx):
                    with m.Case(_OFFSETS["revision"]):
                        m.d.sync += rev_ok.eq(byte[1:] != 0)
                    with m.Case(_OFFSETS["revision"] + 1):
                        m.d.sync += rev_ok.eq(rev_ok | (byte != 0))
                    with m.Case(_OFFSETS["optional_commands"]):
                        m.d.sync += set_features.eq(byte[2])
                    with m.Case(_OFFSETS["address_cycles"]):
                        m.d.sync += [row_cycles.eq(byte[:4]), col_cycles.eq(byte[4:])]
                    with m.Case(_OFFSETS["timing_modes"]):
                        m.d.sync += modes.eq(byte[:6])
                    with m.Case(254):
                        m.d.sync += crc_lo_ok.eq(byte == pcrc.crc[:8])
                    with m.Case(255):
                        with m.If(sig_ok & rev_ok & crc_lo_ok & (byte == pcrc.crc[8:])):
                            m.d.sync += [pp_good.eq(1), left.eq(0),
                                         info.param_copy.eq(copy)]
                        with m.Else():
                            m.d.sync += copy.eq(copy + 1)

        geometry_ok = (~big & (page_size != 0) & (page_size <= self.max_page_size)
                       & (spare_size <= self.max_spare_size)
                       & (ppb != 0) & (ppb <= self.max_pages_per_block)
                       & (blocks != 0) & (blocks <= self.max_blocks)
                       & (row_cycles != 0) & (row_cycles <= self.max_row_cycles)
                       & (col_cycles != 0) & (col_cycles <= 2))
        best = Signal.like(sel)
        m.d.comb += best.eq(0)
        for k in range(1, n_modes):
            with m.If(modes[k] & set_features):
                m.d.comb += best.eq(k)

        col_bytes = [c_col[:8], c_col[8:]]
        row_bytes = [c_row[8 * i:8 * i + 8] for i in range(self.max_row_cycles)]
        addr_byte = Array(col_bytes + row_bytes)[acyc]
        last_acyc = row_cycles + 1
        first_cmd = Array([onfi.CMD_ERASE_1, onfi.CMD_PROGRAM_1, onfi.CMD_READ_1,
                           onfi.CMD_READ_STATUS, onfi.CMD_RESET])[c_op.as_value()]
        confirm_cmd = Array([onfi.CMD_ERASE_2, onfi.CMD_PROGRAM_2, onfi.CMD_READ_2])[
            c_op.as_value()]
        busy_kind = Array([WaitKind.ERASE, WaitKind.PROGRAM, WaitKind.READ, WaitKind.RESET,
                           WaitKind.RESET])[c_op.as_value()]

        with m.FSM(init="POWER-ON") as fsm:
            # ---------------------------------------------------------------- start-up
            with m.State("POWER-ON"):
                then("RESET", BusOp.WAIT, wait=WaitKind.RESET)
            with m.State("RESET"):  # also after a power-on wait that timed out
                then("RESET-WAIT", BusOp.CMD, onfi.CMD_RESET)
            with m.State("RESET-WAIT"):
                then("ID", BusOp.WAIT, wait=WaitKind.RESET)
            with m.State("ID"):
                then("ID-ADDR", BusOp.CMD, onfi.CMD_READ_ID, valid=checked("TIMEOUT"))
            with m.State("ID-ADDR"):
                with m.If(bus(BusOp.ADDR, onfi.READ_ID_ADDR_JEDEC)):
                    m.d.sync += [left.eq(2), idx.eq(0)]
                    m.next = "ID-READ"
            with m.State("ID-READ"):
                m.d.comb += got.eq(eng.rd.valid)
                with m.If(got & (idx == 0)):
                    m.d.sync += info.manufacturer_id.eq(byte)
                with m.If(got & (idx == 1)):
                    m.d.sync += info.device_id.eq(byte)
                with m.If(read_bytes()):
                    m.next = "ONFI"
            with m.State("ONFI"):
                then("ONFI-ADDR", BusOp.CMD, onfi.CMD_READ_ID)
            with m.State("ONFI-ADDR"):
                with m.If(bus(BusOp.ADDR, onfi.READ_ID_ADDR_ONFI)):
                    m.d.sync += [left.eq(len(_SIGNATURE)), idx.eq(0)]
                    m.next = "ONFI-READ"
            with m.State("ONFI-READ"):
                m.d.comb += got.eq(eng.rd.valid)
                with m.If(got):
                    signature()
                with m.If(read_bytes()):
                    m.d.sync += info.onfi.eq(sig_ok)
                    with m.If(sig_ok):
                        m.next = "PARAM"
                    with m.Else():
                        m.next = "ABORT"
            with m.State("PARAM"):
                then("PARAM-ADDR", BusOp.CMD, onfi.CMD_READ_PARAMETER_PAGE)
            with m.State("PARAM-ADDR"):
                then("PARAM-WAIT", BusOp.ADDR, 0x00)
            with m.State("PARAM-WAIT"):
                with m.If(bus(BusOp.WAIT, wait=WaitKind.READ)):
                    m.d.sync += [left.eq(onfi.PARAMETER_PAGE_SIZE * onfi.PARAMETER_PAGE_COPIES),
                                 idx.eq(0), copy.eq(0), pp_good.eq(0)]
                    m.next = "PARAM-READ"
            with m.State("PARAM-READ"):
                m.d.comb += got.eq(eng.rd.valid)
                parameter_page()
                with m.If(read_bytes(valid=checked("ABORT-TIMEOUT"))):
                    with m.If(pp_good):
                        m.next = "PARAM-END"
                    with m.Else():
                        m.next = "ABORT"
            with m.State("PARAM-END"):
                then("CHECK", BusOp.END)
            with m.State("CHECK"):
                with m.If(~geometry_ok):
                    m.next = "FAILED"
                with m.Elif(best != 0):
                    m.d.sync += sel.eq(best)
                    m.next = "FEATURE" if n_modes > 1 else "UNPROTECT"
                with m.Else():
                    m.next = "UNPROTECT"
            if n_modes > 1:  # SET FEATURES of the timing mode
                with m.State("FEATURE"):
                    then("FEATURE-ADDR", BusOp.CMD, onfi.CMD_SET_FEATURES)
                with m.State("FEATURE-ADDR"):
                    with m.If(bus(BusOp.ADDR, onfi.FEATURE_TIMING_MODE)):
                        m.d.sync += left.eq(4)
                        m.next = "FEATURE-DATA"
                with m.State("FEATURE-DATA"):
                    with m.If(bus(BusOp.DIN, Mux(left == 4, sel, 0))):
                        m.d.sync += left.eq(left - 1)
                        with m.If(left == 1):
                            m.next = "FEATURE-WAIT"
                with m.State("FEATURE-WAIT"):
                    then("FEATURE-END", BusOp.WAIT, wait=WaitKind.FEATURE)
                with m.State("FEATURE-END"):
                    with m.If(~eng.busy & eng.timeout):
                        m.d.sync += timed_out.eq(1)
                        with m.If(starting):
                            m.next = "ABORT-TIMEOUT"
                        with m.Else():
                            m.next = "END"
                    with m.If(bus(BusOp.END, valid=~eng.timeout)):
                        m.d.sync += mode.eq(sel)
                        m.next = "FEATURE-ITC"
                with m.State("FEATURE-ITC"):
                    with m.If(bus(BusOp.WAIT, wait=WaitKind.ITC)):
                        with m.If(starting):
                            m.next = "UNPROTECT"
                        with m.Else():
                            m.next = "RESULT"
            with m.State("UNPROTECT"):
                with m.If(bus(BusOp.WAIT, wait=WaitKind.WW)):
                    m.d.sync += wp_n.eq(1)
                    m.next = "READY"
            with m.State("READY"):
                with m.If(~eng.busy):
                    m.d.sync += [info.ready.eq(1), starting.eq(0)]
                    m.next = "IDLE"
            with m.State("TIMEOUT"):
                m.d.sync += info.timeout.eq(1)
                m.next = "FAILED"
            with m.State("ABORT-TIMEOUT"):
                m.d.sync += info.timeout.eq(1)
                m.next = "ABORT"
            with m.State("ABORT"):
                then("FAILED", BusOp.END)
            with m.State("FAILED"):
                m.d.sync += info.failed.eq(1)

            # ---------------------------------------------------------------- commands
            with m.State("IDLE"):
                m.d.comb += cmd.ready.eq(1)
                with m.If(cmd.valid):
                    p = cmd.payload
                    m.d.sync += [c_op.eq(p.op), c_row.eq(p.row), c_col.eq(p.column),
                                 left.eq(p.length), timed_out.eq(0), refused.eq(0),
                                 acyc.eq(Mux(p.op == NandOp.ERASE, 2, 0))]
                    with m.If(p.op.as_value() > max(o.value for o in NandOp)):
                        m.d.sync += refused.eq(1)  # not an operation: ok = 0
                        m.next = "RESULT"
                    with m.Else():
                        m.next = "CMD"
            with m.State("CMD"):
                with m.If(bus(BusOp.CMD, first_cmd)):
                    with m.Switch(c_op):
                        with m.Case(NandOp.STATUS):
                            m.d.sync += left.eq(1)
                            m.next = "STATUS-READ"
                        with m.Case(NandOp.RESET):
                            m.d.sync += mode.eq(0)
                            m.next = "BUSY"
                        with m.Default():
                            m.next = "ADDR"
            with m.State("ADDR"):
                with m.If(bus(BusOp.ADDR, addr_byte)):
                    m.d.sync += acyc.eq(Mux((acyc == 0) & (col_cycles == 1), 2, acyc + 1))
                    with m.If((acyc == last_acyc) & (c_op == NandOp.PROGRAM)):
                        m.next = "DATA"
                    with m.Elif(acyc == last_acyc):
                        m.next = "CONFIRM"
            with m.State("DATA"):
                accept = bus(BusOp.DIN, wdata.payload, valid=wdata.valid & (left != 0))
                m.d.comb += wdata.ready.eq(op.ready & (left != 0))
                with m.If(accept):
                    m.d.sync += left.eq(left - 1)
                with m.If(left == 0):
                    m.next = "CONFIRM"
            with m.State("CONFIRM"):
                then("BUSY", BusOp.CMD, confirm_cmd)
            with m.State("BUSY"):
                then("AFTER", BusOp.WAIT, wait=busy_kind)
            with m.State("AFTER"):
                with m.If(~eng.busy):
                    with m.If(eng.timeout):
                        m.d.sync += timed_out.eq(1)
                        m.next = "END"
                    with m.Elif(c_op == NandOp.READ):
                        m.next = "READ-DATA"
                    with m.Elif(c_op == NandOp.RESET):
                        with m.If(sel != 0):
                            m.next = "FEATURE" if n_modes > 1 else "END"
                        with m.Else():
                            m.next = "END"
                    with m.Else():
                        m.next = "STATUS"
            with m.State("STATUS"):
                with m.If(bus(BusOp.CMD, onfi.CMD_READ_STATUS)):
                    m.d.sync += left.eq(1)
                    m.next = "STATUS-READ"
            with m.State("STATUS-READ"):
                m.d.comb += got.eq(eng.rd.valid)
                with m.If(got):
                    m.d.sync += status.eq(byte)
                with m.If(read_bytes()):
                    m.next = "END"
            with m.State("READ-DATA"):
                with m.If(read_bytes()):
                    m.next = "END"
            with m.State("END"):
                then("RESULT", BusOp.END)
            with m.State("RESULT"):
                program_erase = c_op.as_value().matches(NandOp.ERASE, NandOp.PROGRAM)
                with_status = (program_erase | (c_op == NandOp.STATUS)) & ~timed_out
                # after PROGRAM/ERASE: FAIL clear, and WP_N set (a chip held write
                # protected ignores the operation, whatever its FAIL bit says)
                failed = program_erase & (((status & onfi.STATUS_FAIL) != 0)
                                          | ((status & onfi.STATUS_WP_N) == 0))
                m.d.comb += [
                    result.valid.eq(~eng.busy),
                    result.payload.ok.eq(~timed_out & ~refused & ~failed),
                    result.payload.status.eq(Mux(with_status, status, 0)),
                    result.payload.timeout.eq(timed_out),
                ]
                with m.If(result.valid & result.ready):
                    m.next = "IDLE"

        to_user = fsm.ongoing("READ-DATA")
        m.d.comb += [
            rdata.payload.eq(byte),
            rdata.valid.eq(eng.rd.valid & to_user),
            eng.rd.ready.eq(~to_user | rdata.ready),
        ]
        return m

