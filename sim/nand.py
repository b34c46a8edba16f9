"""A pin-level model of an ONFI 1.0 asynchronous NAND chip (MT29F4G08ABADA by default).

:class:`NandChip` is pure Python (numpy, no cocotb, no amaranth): a cocotb adapter
(:mod:`odoscope.sim.nand_bus`), an amaranth.sim testbench or :class:`NandPinDriver` (a
reference driver in Python) call :meth:`NandChip.step` whenever a pin may have changed,
with the time in ns, and put what it returns on the chip's outputs.

What it models:

- Commands: RESET, READ ID (00h and 20h), READ PARAMETER PAGE (3 copies), READ STATUS,
  SET/GET FEATURES (timing mode), BLOCK ERASE, PAGE PROGRAM, PAGE READ. Commands,
  addresses and data are latched on the rising edge of WE# (CLE/ALE select which); data
  is output on RE#, valid only ``max(tREA after RE# low, tCEA after CE# low)`` and held
  tRHOH after RE# high: before and after that window :meth:`~NandChip.step` returns
  None, so a controller that samples too early or too late reads garbage.
- R/B#: low from tWB after the WE# edge that starts an operation (the latest the spec
  allows) until the busy time (:class:`~odoscope.host.onfi.ArrayTiming`) has passed.
- Every asynchronous timing the controller must respect is checked in the chip's current
  timing mode (mode 0 after power-on and RESET; SET FEATURES 01h changes it):
  a violation raises :class:`NandTimingError` naming the parameter, the time, the
  measured and the required value. Misuse of the protocol (a command while busy, data
  before the address, too many address cycles, bus contention...) raises
  :class:`NandProtocolError`.
- The array: programming only clears bits (``page &= data``), at most ``NOP`` partial
  programs per page between erases (from the parameter page), WP# low blocks program
  and erase (status FAIL, WP_N clear). Faults: factory bad blocks, injected program and
  erase failures, bit flips on read (output only) or persistent, and a power cut that
  tears a page being programmed or a block being erased. Deterministic for a seed.
- :meth:`~NandChip.raw` / :meth:`~NandChip.dump` / :meth:`~NandChip.load`: the raw dump
  (every page with its spare area, in address order), the format the host decodes.

Ref: ONFI 1.0: command set, asynchronous timing diagrams and parameters, status
     register, parameter page, SET/GET FEATURES (timing mode), R/B# and tWB.
Ref: Micron MT29F4G08ABADA datasheet: READ ID bytes, busy times, NOP = 4, factory
     bad-block marks (non-FFh at column 2048 of page 0 or 1), RESET first after power-on,
     WP# behaviour.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..host import onfi
from ..host.format import MT29F4G08ABADA, NandGeometry
from ..host.onfi import (
    TIMING_MODES,
    ArrayTiming,
    OnfiTiming,
    ParameterPage,
    build_parameter_page,
    parse_parameter_page,
)

__all__ = [
    "WP_BLOCKED_BUSY_NS",
    "NandChip",
    "NandError",
    "NandPinDriver",
    "NandProtocolError",
    "NandStats",
    "NandTimingError",
]

#: Busy time of a PROGRAM or ERASE refused because WP# is low (short, but visible on
#: R/B# so that a controller waiting for a busy period does not hang).
WP_BLOCKED_BUSY_NS = 1_000.0

_NEVER = -math.inf
_EPS = 1e-6


class NandError(Exception):
    """Base of the model's errors; the message is meant to be shown as it is."""


class NandTimingError(NandError):
    """A timing parameter the controller must respect was violated, e.g.
    ``tWP violated at 1234.0 ns: WE# low for 40.0 ns, needs 50 ns (mode 0)``."""


class NandProtocolError(NandError):
    """The controller used the chip outside the protocol (command while busy, data
    before the address, too many address cycles, bus contention, ...)."""


class _Out(enum.Enum):
    """What RE# outputs."""

    NONE = "nothing"
    STATUS = "status"
    ID = "READ ID"
    PARAM = "parameter page"
    FEATURES = "GET FEATURES"
    PAGE = "page"


#: The operation names used in messages and in :attr:`NandStats.max_busy_ns`.
_OP_NAMES = {
    onfi.CMD_RESET: "RESET",
    onfi.CMD_READ_ID: "READ ID",
    onfi.CMD_READ_PARAMETER_PAGE: "READ PARAMETER PAGE",
    onfi.CMD_READ_STATUS: "READ STATUS",
    onfi.CMD_ERASE_1: "BLOCK ERASE",
    onfi.CMD_PROGRAM_1: "PAGE PROGRAM",
    onfi.CMD_READ_1: "PAGE READ",
    onfi.CMD_SET_FEATURES: "SET FEATURES",
    onfi.CMD_GET_FEATURES: "GET FEATURES",
}


@dataclass
class NandStats:
    """Counters for tests. ``max_busy_ns`` is the longest busy time (R/B# low) of each
    operation, by name (``"PAGE PROGRAM"``, ``"BLOCK ERASE"``, ``"PAGE READ"``, ...)."""

    commands: int = 0
    resets: int = 0
    programs: int = 0
    erases: int = 0
    reads: int = 0
    parameter_page_reads: int = 0
    status_reads: int = 0
    program_failures: int = 0
    erase_failures: int = 0
    wp_rejections: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    torn_pages: int = 0
    torn_blocks: int = 0
    max_busy_ns: dict[str, float] = field(default_factory=dict)


@dataclass
class _Busy:
    op: str
    t_edge: float  # the WE# rising edge that started it
    t_low: float  # R/B# low from here (t_edge + tWB)
    t_end: float  # ready from here
    finish: Callable[[], None]
    tear: Callable[[float], None] | None = None  # fraction done -> partial effect


@dataclass
class _Pins:
    ce_n: int = 1
    cle: int = 0
    ale: int = 0
    we_n: int = 1
    re_n: int = 1
    wp_n: int = 0
    io: int | None = None


class NandChip:
    """One NAND target (one LUN) driven at its pins; see the module docstring.

    ``geometry`` is the chip's organisation (small ones for tests; ``pages_per_block``
    must be a power of two). The parameter page is ``parameter_page`` (256 bytes) or
    :func:`~odoscope.host.onfi.build_parameter_page` of ``geometry`` with
    ``timing_modes`` and ``programs_per_page``; the address cycles, the partial-page
    program limit and the supported timing modes come from it.

    Faults (all deterministic for ``seed``):

    - ``bad_blocks``: factory bad blocks: random contents, 00h at column
      ``page_size`` (the first spare byte) of page 0 or page 1: a mapping block -> page,
      or blocks whose page is chosen at random. PROGRAM and ERASE of them raise
      :class:`NandProtocolError` unless ``allow_bad_block_access``.
    - ``fail_program`` (pages) and ``fail_program_blocks`` (blocks): PROGRAM of them
      reports FAIL and programs a random part of the page's 0 bits.
    - ``fail_erase`` (blocks): ERASE of them reports FAIL and erases a random part.
    - ``flip_on_read``: a mapping page -> bit positions, or a callable page -> bit
      positions, flipped in the data output of PAGE READ only (bit ``8 * column + k`` is
      bit k of the byte at ``column``). :meth:`flip_bits` flips bits in the array.
    - :meth:`power_cut`: after it the chip ignores its pins (R/B# low); an operation in
      progress is torn. :meth:`power_on` brings it back (RESET needed first again).

    ``require_reset``: a command other than RESET before the first RESET after
    power-on raises. ``busy_jitter``: every busy time is scaled by a seeded uniform
    factor in ``[1 - busy_jitter, 1 + busy_jitter]``.
    """

    def __init__(
        self,
        geometry: NandGeometry = MT29F4G08ABADA,
        *,
        array: ArrayTiming | None = None,
        seed: int = 0,
        parameter_page: bytes | None = None,
        timing_modes: int = 0b111111,
        programs_per_page: int = 4,
        corrupt_first_param_copy: bool = False,
        read_id: bytes = onfi.READ_ID_00,
        bad_blocks: Mapping[int, int] | Iterable[int] = (),
        allow_bad_block_access: bool = False,
        fail_program: Iterable[int] = (),
        fail_program_blocks: Iterable[int] = (),
        fail_erase: Iterable[int] = (),
        flip_on_read: Mapping[int, Iterable[int]] | Callable[[int], Iterable[int]]
        | None = None,
        require_reset: bool = True,
        busy_jitter: float = 0.0,
    ) -> None:
        ppb = geometry.pages_per_block
        if ppb & (ppb - 1):
            raise ValueError(f"pages_per_block must be a power of two, not {ppb}")
        self.geometry = geometry
        self.array_timing = array if array is not None else ArrayTiming()
        self.rng = np.random.default_rng(seed)
        if parameter_page is None:
            parameter_page = build_parameter_page(geometry, timing_modes=timing_modes,
                                                  programs_per_page=programs_per_page)
        self.parameter: ParameterPage = parse_parameter_page(parameter_page)
        if self.parameter.geometry != geometry:
            raise ValueError(f"the parameter page describes {self.parameter.geometry}, "
                             f"not {geometry}")
        copies = bytearray(parameter_page[:onfi.PARAMETER_PAGE_SIZE]
                           * onfi.PARAMETER_PAGE_COPIES)
        if corrupt_first_param_copy:
            copies[100] ^= 0xFF  # LUNs byte: copy 0's CRC no longer matches
        self.parameter_bytes = bytes(copies)
        self.read_id_bytes = bytes(read_id)
        self.row_cycles = self.parameter.row_cycles
        self.column_cycles = self.parameter.column_cycles
        self.programs_per_page = self.parameter.programs_per_page
        self.timing_modes = self.parameter.timing_modes
        self._page_bits = (ppb - 1).bit_length()
        self.busy_jitter = busy_jitter

        self.blocks: dict[int, np.ndarray] = {}  # block -> (pages_per_block, raw) uint8
        self.nop: dict[int, int] = {}  # page -> programs since its erase
        self.allow_bad_block_access = allow_bad_block_access
        if not isinstance(bad_blocks, Mapping):
            bad_blocks = {b: int(self.rng.integers(2)) for b in bad_blocks}
        self.bad_blocks: dict[int, int] = dict(bad_blocks)
        for block, page in sorted(self.bad_blocks.items()):
            self._check_block(block)
            if page not in (0, 1):
                raise ValueError(f"bad block {block}: the mark is on page 0 or 1, not {page}")
            content = self.rng.integers(0, 256, (ppb, geometry.raw_page_size), np.uint8)
            content[page, geometry.page_size] = 0x00
            self.blocks[block] = content
        self.fail_program: set[int] = set(fail_program)
        self.fail_program_blocks: set[int] = set(fail_program_blocks)
        self.fail_erase: set[int] = set(fail_erase)
        self.flip_on_read = flip_on_read
        self.require_reset = require_reset
        self.stats = NandStats()
        self.power_on()

    # ------------------------------------------------------------------ state

    def power_on(self, t_ns: float | None = None) -> None:
        """Power-on state: pins idle (CE#, WE#, RE# high, WP# low), timing mode 0,
        nothing latched, ready; RESET required before any other command (when
        ``require_reset``). The array keeps its contents. ``t_ns`` is the time of the
        power-on (the model's clock must not go back)."""
        self.powered = True
        self._adopt = True  # the first step after power-on takes the pins as they are
        self.reset_seen = False
        self.timing_mode = 0
        self.features: dict[int, bytes] = {onfi.FEATURE_TIMING_MODE: bytes(4)}
        self.fail = False
        self._pins = _Pins()
        if t_ns is not None:
            self._t = t_ns
        elif not hasattr(self, "_t"):
            self._t = _NEVER
        self._busy: _Busy | None = None
        self._last_busy_op = ""
        self._t_ready = _NEVER
        self._t_op_edge = _NEVER
        self._op_twb, self._op_mode = 0.0, 0
        self._cmd: int | None = None
        self._addr: list[int] = []
        self._data_count = 0
        self._prev_latch = ""
        self._column = 0
        self._row = 0
        self._reg = np.full(self.geometry.raw_page_size, 0xFF, np.uint8)
        self._page_loaded = False
        self._feature_data = bytearray()
        self._out = _Out.NONE
        self._out_index = 0
        self._id_bytes = b""
        self._feature_out = b""
        self._value: int | None = None  # the byte of the current RE# cycle
        self._valid_from = math.inf
        self._valid_until = math.inf
        self._drive_until = _NEVER
        self._driving = False
        # last edge / change times
        self._t_we_fall = self._t_we_rise = _NEVER
        self._t_we_latch = _NEVER  # last WE# rising edge with CE# low
        self._t_re_fall = self._t_re_rise = _NEVER
        self._t_ce_fall = self._t_ce_rise = _NEVER
        self._t_cle = self._t_ale = self._t_io = self._t_wp = _NEVER
        self._t_cle_fall = self._t_ale_fall = _NEVER
        self._t_addr_latch = _NEVER

    @property
    def timing(self) -> OnfiTiming:
        """The timings of the chip's current timing mode."""
        return TIMING_MODES[self.timing_mode]

    @property
    def busy(self) -> bool:
        """An operation is in progress (as of the last :meth:`step`)."""
        return self._busy is not None

    def power_cut(self, t_ns: float) -> None:
        """Cut the power at ``t_ns``: operations finished by then complete; one still in
        progress is torn (PROGRAM: a random part of the page's 0 bits programmed, in
        proportion to the time it ran; ERASE: a random part of the block's 0 bits
        erased); after it :meth:`step` returns ``(None, 0)`` until :meth:`power_on`."""
        if not self.powered:
            return
        self._advance(t_ns)
        self._abort(t_ns)
        self.powered = False

    # ------------------------------------------------------------------ array

    def _check_block(self, block: int) -> None:
        if not 0 <= block < self.geometry.blocks:
            raise ValueError(f"block {block} is beyond the chip ({self.geometry.blocks} blocks)")

    def _block(self, block: int, create: bool = False) -> np.ndarray | None:
        content = self.blocks.get(block)
        if content is None and create:
            g = self.geometry
            content = np.full((g.pages_per_block, g.raw_page_size), 0xFF, np.uint8)
            self.blocks[block] = content
        return content

    def read_page(self, page: int) -> bytes:
        """The array's content of ``page`` (main and spare), without read flips."""
        block, index = divmod(page, self.geometry.pages_per_block)
        self._check_block(block)
        content = self._block(block)
        if content is None:
            return b"\xff" * self.geometry.raw_page_size
        return content[index].tobytes()

    def flip_bits(self, page: int, positions: Iterable[int]) -> None:
        """Flip bits of ``page`` in the array (a persistent error; bit ``8 * column + k``
        is bit k of the byte at ``column``)."""
        block, index = divmod(page, self.geometry.pages_per_block)
        self._check_block(block)
        row = self._block(block, create=True)[index]
        for bit in positions:
            column, k = divmod(int(bit), 8)
            if not 0 <= column < self.geometry.raw_page_size:
                raise ValueError(f"bit {bit} is beyond the page ({self.geometry.raw_page_size} "
                                 "bytes)")
            row[column] ^= 1 << k

    def raw(self) -> bytes:
        """The raw dump: every page with its spare area, in address order, bad blocks
        included (``geometry.raw_size`` bytes; 553 MB for the full MT29F4G08ABADA: use
        :meth:`dump` for those)."""
        return b"".join(self._iter_blocks())

    def _iter_blocks(self) -> Iterable[bytes]:
        g = self.geometry
        erased = b"\xff" * (g.pages_per_block * g.raw_page_size)
        for block in range(g.blocks):
            content = self.blocks.get(block)
            yield erased if content is None else content.tobytes()

    def dump(self, path: str | Path) -> None:
        """Write :meth:`raw` to ``path``, one block at a time."""
        with open(path, "wb") as f:
            for chunk in self._iter_blocks():
                f.write(chunk)

    def load(self, image: str | Path | bytes | bytearray | memoryview) -> None:
        """Replace the array by a raw dump (a path or the bytes), exactly
        ``geometry.raw_size`` bytes. Pages that are not all FFh count as programmed
        once since their erase."""
        g = self.geometry
        block_size = g.pages_per_block * g.raw_page_size
        if isinstance(image, (str, Path)):
            size = Path(image).stat().st_size
            data = np.memmap(image, np.uint8, "r") if size else np.zeros(0, np.uint8)
        else:
            data = np.frombuffer(bytes(image), np.uint8)
            size = len(data)
        if size != g.raw_size:
            raise ValueError(f"image of {size} bytes, the chip holds {g.raw_size} "
                             f"({g.pages} pages of {g.raw_page_size} bytes)")
        self.blocks.clear()
        self.nop.clear()
        for block in range(g.blocks):
            chunk = np.asarray(data[block * block_size:(block + 1) * block_size])
            if np.all(chunk == 0xFF):
                continue
            content = chunk.reshape(g.pages_per_block, g.raw_page_size).copy()
            self.blocks[block] = content
            for index in np.flatnonzero(np.any(content != 0xFF, axis=1)):
                self.nop[block * g.pages_per_block + int(index)] = 1

    # ------------------------------------------------------------------ pins

    def step(self, t_ns: float, ce_n: int, cle: int, ale: int, we_n: int, re_n: int,
             wp_n: int, io: int | None) -> tuple[int | None, int]:
        """Advance to ``t_ns`` with the pins as they are now; returns ``(out, rb_n)``.

        Call it at least at every pin change (calling it more often, e.g. every clock,
        is harmless). ``io`` is the byte the controller drives, or None when it does not
        drive IO. ``out`` is the byte the chip drives and that is valid at ``t_ns``, or
        None when it does not drive or the data is not valid yet (or any more); a bus
        model should then read an arbitrary value. ``rb_n`` is R/B#. The first call after
        power-on takes the pins as they are (no edges). Edges at the same
        instant are taken in the order: WE#/RE# rising, then level changes (CE#, CLE,
        ALE, IO, WP#), then WE#/RE# falling.

        Raises :class:`NandTimingError` or :class:`NandProtocolError`. See
        :meth:`next_event_ns` for when outputs change without a pin change.
        """
        if not self.powered:
            return None, 0
        if t_ns < self._t:
            raise ValueError(f"time went back from {self._t} ns to {t_ns} ns")
        self._t = t_ns
        self._advance(t_ns)
        p = self._pins
        t = t_ns
        if self._adopt:
            self._adopt = False
            p.ce_n, p.cle, p.ale, p.we_n, p.re_n, p.wp_n, p.io = (ce_n, cle, ale, we_n, re_n,
                                                                  wp_n, io)
            return None, self._rb_n(t)
        if p.we_n == 0 and we_n:
            self._we_rise(t)
        if p.re_n == 0 and re_n:
            self._re_rise(t)
        if ce_n != p.ce_n:
            self._ce_change(t, ce_n)
        if cle != p.cle:
            self._hold_check(t, "tCLH", "CLE")
            self._t_cle = t
            if not cle:
                self._t_cle_fall = t
            p.cle = cle
        if ale != p.ale:
            self._hold_check(t, "tALH", "ALE")
            self._t_ale = t
            if not ale:
                self._t_ale_fall = t
            p.ale = ale
        if io != p.io:
            self._hold_check(t, "tDH", "IO")
            self._t_io = t
            p.io = io
        if wp_n != p.wp_n:
            self._t_wp = t
            p.wp_n = wp_n
        if p.we_n and not we_n:
            self._we_fall(t)
        if p.re_n and not re_n:
            self._re_fall(t)
        if io is not None and self._drives(t):
            why = "RE# low" if not p.re_n else "within tRHZ/tCHZ of the end of its output"
            raise NandProtocolError(f"bus contention at {t:.1f} ns: the controller drives IO "
                                    f"(0x{io:02X}) while the chip drives it ({why})")
        return self._output(t), self._rb_n(t)

    def next_event_ns(self, t_ns: float) -> float | None:
        """The next time after ``t_ns`` at which the outputs of :meth:`step` may change
        without any pin change (R/B# low, ready, output data valid or no longer valid,
        end of the chip's drive), or None. A bus model should call :meth:`step` again
        then."""
        if not self.powered:
            return None
        times = [self._valid_from, self._valid_until, self._drive_until]
        if self._busy is not None:
            times += [self._busy.t_low, self._busy.t_end]
        future = [x for x in times if x > t_ns and math.isfinite(x)]
        return min(future) if future else None

    def drives(self, t_ns: float) -> bool:
        """The chip drives IO at ``t_ns`` (RE# and CE# low, or less than tRHZ after RE#
        high or tCHZ after CE# high)."""
        return self.powered and self._drives(t_ns)

    def _drives(self, t: float) -> bool:
        p = self._pins
        if not p.ce_n and not p.re_n:
            return True
        return t < self._drive_until

    def _output(self, t: float) -> int | None:
        if self._value is None or self._pins.ce_n:
            return None
        if self._valid_from - _EPS <= t < self._valid_until:
            return self._value
        return None

    def _rb_n(self, t: float) -> int:
        b = self._busy
        return 0 if b is not None and t >= b.t_low - _EPS else 1

    # ------------------------------------------------------------------ checks

    def _violation(self, name: str, t: float, what: str, measured: float) -> None:
        required = getattr(self.timing, name)
        if measured < required - _EPS:
            text = what.format(m=f"{measured:.1f}")
            raise NandTimingError(f"{name} violated at {t:.1f} ns: {text}, needs "
                                  f"{required:g} ns (mode {self.timing_mode})")

    def _hold_check(self, t: float, name: str, pin: str) -> None:
        if self._pins.ce_n or self._t_we_latch != self._t_we_rise:
            return
        self._violation(name, t, f"{pin} changed {{m}} ns after WE# rising", t - self._t_we_rise)

    def _wb_check(self, t: float, strobe: str) -> None:
        # tWB of the mode the operation started in (RESET returns to mode 0 meanwhile)
        if t < self._t_op_edge + self._op_twb - _EPS:
            raise NandTimingError(
                f"tWB violated at {t:.1f} ns: {strobe} low {t - self._t_op_edge:.1f} ns after "
                f"the WE# edge that started {self._last_busy_op}, needs {self._op_twb:g} ns "
                f"(mode {self._op_mode})")

    def _protocol(self, t: float, message: str) -> None:
        raise NandProtocolError(f"at {t:.1f} ns: {message}")

    # ------------------------------------------------------------------ edges

    def _ce_change(self, t: float, ce_n: int) -> None:
        p = self._pins
        if ce_n:
            if self._t_we_latch == self._t_we_rise and p.we_n:
                self._violation("tCH", t, "CE# high {m} ns after WE# rising",
                                t - self._t_we_rise)
            if self._drives(t):
                self._drive_until = max(self._drive_until, t + self.timing.tCHZ)
            self._t_ce_rise = t
            self._value = None
        else:
            self._t_ce_fall = t
        p.ce_n = ce_n

    def _we_fall(self, t: float) -> None:
        p = self._pins
        p.we_n = 0
        if not p.ce_n:
            if not p.re_n:
                self._protocol(t, "WE# low while RE# is low")
            self._violation("tWH", t, "WE# high for {m} ns", t - self._t_we_rise)
            self._violation("tWC", t, "WE# cycle of {m} ns", t - self._t_we_fall)
            self._violation("tRHW", t, "WE# low {m} ns after RE# high", t - self._t_re_rise)
            self._violation("tWW", t, "WE# low {m} ns after WP# changed", t - self._t_wp)
            self._wb_check(t, "WE#")
        self._t_we_fall = t

    def _we_rise(self, t: float) -> None:
        p = self._pins
        p.we_n = 1
        if p.ce_n:
            self._t_we_rise = t
            return
        self._violation("tWP", t, "WE# low for {m} ns", t - self._t_we_fall)
        self._violation("tCS", t, "CE# low {m} ns before WE# rising", t - self._t_ce_fall)
        self._violation("tCLS", t, "CLE changed {m} ns before WE# rising", t - self._t_cle)
        self._violation("tALS", t, "ALE changed {m} ns before WE# rising", t - self._t_ale)
        self._violation("tDS", t, "IO changed {m} ns before WE# rising", t - self._t_io)
        self._t_we_rise = self._t_we_latch = t
        if p.cle and p.ale:
            self._protocol(t, "CLE and ALE both high at a WE# rising edge")
        if p.io is None:
            self._protocol(t, "WE# rising edge with IO not driven")
        value = p.io & 0xFF
        if p.cle:
            self._latch_command(t, value)
            self._prev_latch = "command"
        elif p.ale:
            self._latch_address(t, value)
            self._prev_latch = "address"
            self._t_addr_latch = t
        else:
            if self._prev_latch == "address":
                self._violation("tADL", t, "first data {m} ns after the last address cycle",
                                t - self._t_addr_latch)
            self._latch_data(t, value)
            self._prev_latch = "data"

    def _re_fall(self, t: float) -> None:
        p = self._pins
        p.re_n = 0
        if p.ce_n:
            self._t_re_fall = t
            return
        if not p.we_n:
            self._protocol(t, "RE# low while WE# is low")
        if p.cle or p.ale:
            self._protocol(t, f"RE# low while {'CLE' if p.cle else 'ALE'} is high")
        self._violation("tREH", t, "RE# high for {m} ns", t - self._t_re_rise)
        self._violation("tRC", t, "RE# cycle of {m} ns", t - self._t_re_fall)
        self._violation("tAR", t, "RE# low {m} ns after ALE low", t - self._t_ale_fall)
        self._violation("tCLR", t, "RE# low {m} ns after CLE low", t - self._t_cle_fall)
        self._violation("tWHR", t, "RE# low {m} ns after WE# rising", t - self._t_we_rise)
        self._wb_check(t, "RE#")
        self._t_re_fall = t
        if self._cmd == onfi.CMD_READ_1 and not self._addr and self._page_loaded:
            self._cmd = None  # 00h after READ STATUS: back to data output
            self._out = _Out.PAGE
        if self._out is not _Out.STATUS:
            if self._busy is not None:
                self._protocol(t, f"RE# low while busy ({self._busy.op} until "
                               f"{self._busy.t_end:.1f} ns)")
            if self._t_ready > self._t_we_latch:
                self._violation("tRR", t, "RE# low {m} ns after ready", t - self._t_ready)
        self._value = self._next_output(t)
        self._valid_from = max(t + self.timing.tREA, self._t_ce_fall + self.timing.tCEA)
        self._valid_until = math.inf
        self.stats.bytes_out += 1

    def _re_rise(self, t: float) -> None:
        p = self._pins
        p.re_n = 1
        if p.ce_n:
            self._t_re_rise = t
            return
        self._violation("tRP", t, "RE# low for {m} ns", t - self._t_re_fall)
        self._t_re_rise = t
        self._valid_until = t + self.timing.tRHOH
        self._drive_until = max(self._drive_until, t + self.timing.tRHZ)

    def _next_output(self, t: float) -> int | None:
        out = self._out
        i = self._out_index
        self._out_index += 1
        if out is _Out.STATUS:
            self.stats.status_reads += 1
            return self.status()
        if out is _Out.ID:
            return self._id_bytes[i] if i < len(self._id_bytes) else None
        if out is _Out.PARAM:
            return self.parameter_bytes[i % len(self.parameter_bytes)]
        if out is _Out.FEATURES:
            return self._feature_out[i] if i < len(self._feature_out) else None
        if out is _Out.PAGE:
            if self._column >= self.geometry.raw_page_size:
                self._protocol(t, f"data output beyond the page (column {self._column} of "
                               f"{self.geometry.raw_page_size})")
            value = int(self._reg[self._column])
            self._column += 1
            return value
        self._protocol(t, "RE# low with nothing to output"
                       + (f" (after {self._cmd:02X}h)" if self._cmd is not None else ""))
        return None

    def status(self) -> int:
        """The status register now: RDY and ARDY when ready, FAIL of the last PROGRAM or
        ERASE (when ready), WP_N from the WP# pin."""
        value = onfi.STATUS_WP_N if self._pins.wp_n else 0
        if self._busy is None:
            value |= onfi.STATUS_RDY | onfi.STATUS_ARDY
            if self.fail:
                value |= onfi.STATUS_FAIL
        return value

    # ------------------------------------------------------------------ protocol

    def _address_cycles(self, cmd: int) -> int:
        if cmd in (onfi.CMD_PROGRAM_1, onfi.CMD_READ_1):
            return self.column_cycles + self.row_cycles
        if cmd == onfi.CMD_ERASE_1:
            return self.row_cycles
        return 1

    def _address_text(self, cmd: int) -> str:
        if cmd in (onfi.CMD_PROGRAM_1, onfi.CMD_READ_1):
            return f"{self.column_cycles} column + {self.row_cycles} row"
        if cmd == onfi.CMD_ERASE_1:
            return f"{self.row_cycles} row"
        return "1"

    def _sequence_open(self) -> bool:
        """A command sequence expects more cycles (and may not be interrupted)."""
        cmd = self._cmd
        if cmd is None:
            return False
        if cmd == onfi.CMD_READ_1 and not self._addr:
            return False  # 00h alone: back to read mode, may be left
        return True

    def _latch_command(self, t: float, c: int) -> None:
        self.stats.commands += 1
        busy = self._busy
        if c != onfi.CMD_RESET:
            if self.require_reset and not self.reset_seen:
                self._protocol(t, f"command {c:02X}h before the first RESET after power-on")
            if busy is not None and c != onfi.CMD_READ_STATUS:
                self._protocol(t, f"command {c:02X}h while busy ({busy.op} until "
                               f"{busy.t_end:.1f} ns)")
        if c in (onfi.CMD_ERASE_2, onfi.CMD_PROGRAM_2, onfi.CMD_READ_2):
            self._confirm(t, c)
            return
        if self._sequence_open() and c not in (onfi.CMD_RESET, onfi.CMD_READ_STATUS):
            self._protocol(t, f"command {c:02X}h interrupts {_OP_NAMES[self._cmd]} "
                           f"({self._cmd:02X}h) after {len(self._addr)} address cycles")
        if c == onfi.CMD_READ_STATUS:
            if self._sequence_open():
                self._protocol(t, f"command 70h interrupts {_OP_NAMES[self._cmd]} "
                               f"({self._cmd:02X}h) after {len(self._addr)} address cycles")
            self._out, self._out_index = _Out.STATUS, 0
            if self._cmd == onfi.CMD_READ_1:
                self._cmd = None
            return
        if c not in _OP_NAMES:
            self._protocol(t, f"unsupported command {c:02X}h")
        self._cmd, self._addr, self._data_count = c, [], 0
        self._out, self._out_index = _Out.NONE, 0
        if c == onfi.CMD_RESET:
            self._reset(t)
        elif c == onfi.CMD_PROGRAM_1:
            self._reg[:] = 0xFF
            self._page_loaded = False
        elif c == onfi.CMD_SET_FEATURES:
            self._feature_data = bytearray()

    def _reset(self, t: float) -> None:
        self.stats.resets += 1
        self._abort(t)
        self.reset_seen = True
        self.fail = False
        self._page_loaded = False
        self._cmd = None

        def finish() -> None:
            self.timing_mode = 0
            self.features[onfi.FEATURE_TIMING_MODE] = bytes(4)

        self._start_busy(t, "RESET", self.array_timing.t_rst_ns, finish)

    def _abort(self, t: float) -> None:
        """Stop the operation in progress at ``t`` (RESET, power cut): tear it."""
        b = self._busy
        if b is None:
            return
        if b.tear is not None:
            span = b.t_end - b.t_edge
            b.tear(min(max((t - b.t_edge) / span, 0.0), 1.0) if span > 0 else 1.0)
        self._busy = None

    def _latch_address(self, t: float, a: int) -> None:
        if self._busy is not None:
            self._protocol(t, f"address cycle while busy ({self._busy.op})")
        cmd = self._cmd
        if cmd is None or cmd in (onfi.CMD_RESET,):
            self._protocol(t, "address cycle without a command that takes one")
        need = self._address_cycles(cmd)
        if len(self._addr) >= need or (cmd == onfi.CMD_PROGRAM_1 and self._data_count):
            self._protocol(t, f"too many address cycles for {_OP_NAMES[cmd]}: "
                           f"{len(self._addr) + 1} ({self._address_text(cmd)})")
        self._addr.append(a)
        if len(self._addr) < need:
            return
        if cmd == onfi.CMD_READ_ID:
            if a == onfi.READ_ID_ADDR_JEDEC:
                self._id_bytes = self.read_id_bytes
            elif a == onfi.READ_ID_ADDR_ONFI:
                self._id_bytes = onfi.READ_ID_20
            else:
                self._protocol(t, f"READ ID address {a:02X}h (00h or 20h)")
            self._out, self._out_index, self._cmd = _Out.ID, 0, None
        elif cmd == onfi.CMD_READ_PARAMETER_PAGE:
            if a != 0x00:
                self._protocol(t, f"READ PARAMETER PAGE address {a:02X}h (00h)")
            self.stats.parameter_page_reads += 1
            self._cmd = None

            def finish() -> None:
                if self._out is _Out.NONE:
                    self._out, self._out_index = _Out.PARAM, 0

            self._start_busy(t, "READ PARAMETER PAGE", self.array_timing.t_r_ns, finish)
        elif cmd == onfi.CMD_GET_FEATURES:
            self._cmd = None
            value = self.features.get(a, bytes(4))

            def finish() -> None:
                self._feature_out = value
                if self._out is _Out.NONE:
                    self._out, self._out_index = _Out.FEATURES, 0

            self._start_busy(t, "GET FEATURES", self.array_timing.t_feat_ns, finish)
        elif cmd in (onfi.CMD_PROGRAM_1, onfi.CMD_READ_1):
            self._decode(t, with_column=True)
        elif cmd == onfi.CMD_ERASE_1:
            self._decode(t, with_column=False)

    def _decode(self, t: float, with_column: bool) -> None:
        g = self.geometry
        cc = self.column_cycles if with_column else 0
        column = sum(b << (8 * i) for i, b in enumerate(self._addr[:cc]))
        row = sum(b << (8 * i) for i, b in enumerate(self._addr[cc:]))
        block = row >> self._page_bits
        if block >= g.blocks:
            self._protocol(t, f"row address 0x{row:X} is beyond the chip ({g.blocks} blocks "
                           f"of {g.pages_per_block} pages)")
        if column >= g.raw_page_size:
            self._protocol(t, f"column {column} is beyond the page ({g.raw_page_size} bytes)")
        self._column = column
        self._row = row

    @property
    def _page(self) -> int:
        block = self._row >> self._page_bits
        return block * self.geometry.pages_per_block + (self._row & ((1 << self._page_bits) - 1))

    def _latch_data(self, t: float, d: int) -> None:
        if self._busy is not None:
            self._protocol(t, f"data cycle while busy ({self._busy.op})")
        cmd = self._cmd
        if cmd == onfi.CMD_PROGRAM_1:
            need = self._address_cycles(cmd)
            if len(self._addr) < need:
                self._protocol(t, f"data cycle before the address is complete "
                               f"({len(self._addr)} of {need} address cycles)")
            if self._column >= self.geometry.raw_page_size:
                self._protocol(t, f"data byte beyond the page (column {self._column} of "
                               f"{self.geometry.raw_page_size})")
            self._reg[self._column] = d
            self._column += 1
            self._data_count += 1
            self.stats.bytes_in += 1
        elif cmd == onfi.CMD_SET_FEATURES:
            if not self._addr:
                self._protocol(t, "data cycle before the SET FEATURES address")
            self._feature_data.append(d)
            if len(self._feature_data) == 4:
                self._set_features(t, self._addr[0], bytes(self._feature_data))
        else:
            after = f" (after {cmd:02X}h)" if cmd is not None else ""
            self._protocol(t, f"data cycle without PAGE PROGRAM or SET FEATURES{after}")

    def _set_features(self, t: float, address: int, value: bytes) -> None:
        self._cmd = None
        if address == onfi.FEATURE_TIMING_MODE:
            mode = value[0] & 0x0F
            if mode >= len(TIMING_MODES) or not self.timing_modes >> mode & 1:
                self._protocol(t, f"SET FEATURES timing mode {mode} is not supported (timing "
                               f"modes 0x{self.timing_modes:02X})")

            def finish() -> None:
                self.timing_mode = mode
                self.features[address] = value
        else:
            def finish() -> None:
                self.features[address] = value

        self._start_busy(t, "SET FEATURES", self.array_timing.t_feat_ns, finish)

    def _confirm(self, t: float, c: int) -> None:
        first = {onfi.CMD_ERASE_2: onfi.CMD_ERASE_1, onfi.CMD_PROGRAM_2: onfi.CMD_PROGRAM_1,
                 onfi.CMD_READ_2: onfi.CMD_READ_1}[c]
        name = _OP_NAMES[first]
        if self._cmd != first:
            self._protocol(t, f"command {c:02X}h without {first:02X}h ({name})")
        need = self._address_cycles(first)
        if len(self._addr) < need:
            self._protocol(t, f"{name} confirmed ({c:02X}h) after {len(self._addr)} address "
                           f"cycles, needs {need}")
        self._cmd = None
        if c == onfi.CMD_ERASE_2:
            self._erase(t)
        elif c == onfi.CMD_PROGRAM_2:
            self._program(t)
        else:
            self._read(t)

    def _start_busy(self, t: float, op: str, duration: float, finish: Callable[[], None],
                    tear: Callable[[float], None] | None = None) -> None:
        if self.busy_jitter:
            duration *= 1 + self.busy_jitter * float(self.rng.uniform(-1, 1))
        t_low = t + self.timing.tWB
        self._busy = _Busy(op, t, t_low, t_low + duration, finish, tear)
        self._last_busy_op = op
        self._t_op_edge = t
        self._op_twb, self._op_mode = self.timing.tWB, self.timing_mode

    def _advance(self, t: float) -> None:
        b = self._busy
        if b is not None and t >= b.t_end - _EPS:
            self._busy = None
            b.finish()
            self._t_ready = b.t_end
            busy = b.t_end - b.t_low
            if busy > self.stats.max_busy_ns.get(b.op, -1.0):
                self.stats.max_busy_ns[b.op] = busy

    def _wp_blocked(self, t: float, op: str) -> bool:
        if self._pins.wp_n:
            return False
        self.stats.wp_rejections += 1
        self.fail = True
        self._start_busy(t, op, WP_BLOCKED_BUSY_NS, lambda: None)
        return True

    def _bad_block_check(self, t: float, op: str, block: int) -> None:
        if block in self.bad_blocks and not self.allow_bad_block_access:
            self._protocol(t, f"{op} of factory bad block {block}")

    def _program(self, t: float) -> None:
        page = self._page
        block, index = divmod(page, self.geometry.pages_per_block)
        self.stats.programs += 1
        if self._wp_blocked(t, "PAGE PROGRAM"):
            return
        self._bad_block_check(t, "PAGE PROGRAM", block)
        count = self.nop.get(page, 0) + 1
        if count > self.programs_per_page:
            self._protocol(t, f"page {page} programmed {count} times since its erase, the "
                           f"partial-page program limit is {self.programs_per_page}")
        self.nop[page] = count
        data = self._reg.copy()
        fails = page in self.fail_program or block in self.fail_program_blocks

        def apply(fraction: float) -> None:
            row = self._block(block, create=True)[index]
            if fraction >= 1.0:
                row &= data
                return
            clear = ~data & row  # bits the program turns from 1 to 0
            bits = np.unpackbits(clear)
            keep = self.rng.random(bits.size) < fraction
            row &= ~np.packbits(bits & keep)

        def finish() -> None:
            self.fail = fails
            if fails:
                self.stats.program_failures += 1
                apply(0.5)
            else:
                apply(1.0)

        def tear(fraction: float) -> None:
            self.stats.torn_pages += 1
            apply(fraction)

        self.fail = False
        self._start_busy(t, "PAGE PROGRAM", self.array_timing.t_prog_ns, finish, tear)

    def _erase(self, t: float) -> None:
        block = self._row >> self._page_bits
        self.stats.erases += 1
        if self._wp_blocked(t, "BLOCK ERASE"):
            return
        self._bad_block_check(t, "BLOCK ERASE", block)
        fails = block in self.fail_erase
        ppb = self.geometry.pages_per_block

        def apply(fraction: float) -> None:
            for page in range(block * ppb, (block + 1) * ppb):
                self.nop.pop(page, None)
            if fraction >= 1.0:
                self.blocks.pop(block, None)
                return
            content = self._block(block)
            if content is None:
                return
            bits = np.unpackbits(~content)  # 0 bits of the block
            flip = bits & (self.rng.random(bits.size) < fraction)
            content |= np.packbits(flip).reshape(content.shape)

        def finish() -> None:
            self.fail = fails
            if fails:
                self.stats.erase_failures += 1
                apply(0.5)
            else:
                apply(1.0)

        def tear(fraction: float) -> None:
            self.stats.torn_blocks += 1
            apply(fraction)

        self.fail = False
        self._start_busy(t, "BLOCK ERASE", self.array_timing.t_bers_ns, finish, tear)

    def _read(self, t: float) -> None:
        page = self._page
        self.stats.reads += 1
        self._page_loaded = False

        def finish() -> None:
            self._reg = np.frombuffer(self.read_page(page), np.uint8).copy()
            flips = self.flip_on_read
            if flips is not None:
                positions = flips(page) if callable(flips) else flips.get(page, ())
                for bit in positions:
                    column, k = divmod(int(bit), 8)
                    self._reg[column] ^= 1 << k
            self._page_loaded = True
            if self._out is _Out.NONE:
                self._out, self._out_index = _Out.PAGE, 0

        self._start_busy(t, "PAGE READ", self.array_timing.t_r_ns, finish)


# --------------------------------------------------------------------------- driver


class NandPinDriver:
    """A reference controller in Python: performs each operation on a
    :class:`NandChip` at its pins with the timings of ``timing`` (normally those of the
    chip's mode; a deliberately short one produces that violation), keeping its own
    clock ``t`` in ns.

    Every cycle places each change exactly at its limit: CLE/ALE ``tCLS``/``tALS``,
    IO ``tDS`` and WE# falling ``tWP`` before the WE# rising edge, which comes as soon as
    tWH, tWC, tRHW, tWW, tCS, tADL and the holds of the previous cycle allow; a read
    cycle lowers RE# at the latest of tWHR, tCLR, tAR, tREH, tRC and tRR and samples
    IO ``max(tRP, tREA, tCEA)`` later, just before raising RE#. After a command that
    starts an operation it waits tWB, then for R/B# high. After SET FEATURES of the
    timing mode and after RESET it follows the chip's new mode when ``follow_mode``.
    ``release_ce``: CE# goes high after every operation (and low again before the
    next), else it stays low.
    """

    def __init__(self, chip: NandChip, timing: OnfiTiming | None = None, *,
                 t0: float = 0.0, follow_mode: bool = True, release_ce: bool = False) -> None:
        self.chip = chip
        self.timing = timing if timing is not None else TIMING_MODES[chip.timing_mode]
        self.follow_mode = follow_mode
        self.release_ce = release_ce
        self.t = t0
        self.pins = _Pins(wp_n=1)
        self.out: int | None = None
        self.rb_n = 1
        self._t_we_fall = self._t_we_rise = self._t_re_fall = self._t_re_rise = _NEVER
        self._t_ce_fall = self._t_ce_rise = self._t_cle_fall = self._t_ale_fall = _NEVER
        self._t_addr = self._t_ready = _NEVER
        self._t_wp = t0  # WP# goes high at t0
        self._hold = {"cle": _NEVER, "ale": _NEVER, "io": _NEVER}
        self._prev_latch = ""
        self._apply(t0)

    # ------------------------------------------------------------------ low level

    def _apply(self, t: float, **changes: int | None) -> int | None:
        """Change pins at ``t`` (not before the driver's clock) and step the chip."""
        if t < self.t - _EPS:
            raise ValueError(f"driver time went back from {self.t} to {t}")
        self.t = max(self.t, t)
        for name, value in changes.items():
            setattr(self.pins, name, value)
        p = self.pins
        self.out, self.rb_n = self.chip.step(self.t, p.ce_n, p.cle, p.ale, p.we_n, p.re_n,
                                             p.wp_n, p.io)
        return self.out

    def _schedule(self, events: list[tuple[float, dict[str, int | None]]]) -> None:
        for t, changes in sorted(events, key=lambda e: e[0]):
            self._apply(t, **changes)

    def set_pins(self, **changes: int | None) -> int | None:
        """Change pins now, with no timing of the driver's own (for tests that build
        their own sequences), and step the chip; returns the chip's output."""
        p, t = self.pins, self.t
        for name, value in changes.items():
            old = getattr(p, name)
            if value == old:
                continue
            if name == "we_n":
                self._t_we_rise, self._t_we_fall = ((t, self._t_we_fall) if value
                                                    else (self._t_we_rise, t))
            elif name == "re_n":
                self._t_re_rise, self._t_re_fall = ((t, self._t_re_fall) if value
                                                    else (self._t_re_rise, t))
            elif name == "ce_n":
                self._t_ce_rise, self._t_ce_fall = ((t, self._t_ce_fall) if value
                                                    else (self._t_ce_rise, t))
            elif name == "cle" and not value:
                self._t_cle_fall = t
            elif name == "ale" and not value:
                self._t_ale_fall = t
            elif name == "wp_n":
                self._t_wp = t
        return self._apply(t, **changes)

    def set_wp(self, wp_n: int) -> None:
        """Drive WP# now."""
        self.set_pins(wp_n=wp_n)

    def wait(self, ns: float) -> None:
        """Let ``ns`` pass (and step the chip at the end)."""
        self._apply(self.t + ns)

    def _select(self) -> None:
        if self.pins.ce_n:
            t = max(self.t, self._t_ce_rise + self.timing.tCEH)
            self._t_ce_fall = t
            self._apply(t, ce_n=0)

    def _deselect(self) -> None:
        if self.release_ce and not self.pins.ce_n:
            T = self.timing
            t = max(self.t, self._t_we_rise + T.tCH, self._t_re_rise + T.tRHZ)
            self._t_ce_rise = t
            self._apply(t, ce_n=1)

    def latch(self, kind: str, value: int) -> float:
        """One WE# cycle: ``kind`` is "command", "address" or "data". Returns the time of
        the WE# rising edge."""
        self._select()
        T, p, now = self.timing, self.pins, self.t
        cle, ale = {"command": (1, 0), "address": (0, 1), "data": (0, 0)}[kind]
        r = max(now + T.tWP, self._t_we_rise + T.tWH + T.tWP, self._t_we_fall + T.tWC + T.tWP,
                self._t_re_rise + T.tRHW + T.tWP, self._t_wp + T.tWW + T.tWP,
                self._t_ce_fall + T.tCS)
        if cle != p.cle:
            r = max(r, now + T.tCLS, self._hold["cle"] + T.tCLS)
        if ale != p.ale:
            r = max(r, now + T.tALS, self._hold["ale"] + T.tALS)
        if value != p.io:
            r = max(r, now + T.tDS, self._hold["io"] + T.tDS)
        if kind == "data" and self._prev_latch == "address":
            r = max(r, self._t_addr + T.tADL)
        events: list[tuple[float, dict[str, int | None]]] = []
        if cle != p.cle:
            events.append((r - T.tCLS, {"cle": cle}))
            if not cle:
                self._t_cle_fall = r - T.tCLS
        if ale != p.ale:
            events.append((r - T.tALS, {"ale": ale}))
            if not ale:
                self._t_ale_fall = r - T.tALS
        if value != p.io:
            events.append((r - T.tDS, {"io": value}))
        events.append((r - T.tWP, {"we_n": 0}))
        self._schedule(events)
        self._t_we_fall = r - T.tWP
        self._apply(r, we_n=1)
        self._t_we_rise = r
        self._hold = {"cle": r + T.tCLH, "ale": r + T.tALH, "io": r + T.tDH}
        self._prev_latch = kind
        if kind == "address":
            self._t_addr = r
        return r

    def read_cycle(self, after_busy: bool = False) -> int | None:
        """One RE# cycle; returns the byte sampled just before RE# rises (None if the
        chip's output was not valid then). ``after_busy``: the first read after R/B#
        went high (tRR)."""
        self._select()
        T, p = self.timing, self.pins
        events: list[tuple[float, dict[str, int | None]]] = []
        if p.cle:
            tc = max(self.t, self._hold["cle"])
            events.append((tc, {"cle": 0}))
            self._t_cle_fall = tc
        if p.ale:
            ta = max(self.t, self._hold["ale"])
            events.append((ta, {"ale": 0}))
            self._t_ale_fall = ta
        if p.io is not None:
            events.append((max(self.t, self._hold["io"]), {"io": None}))
        self._schedule(events)
        f = max(self.t, self._t_we_rise + T.tWHR, self._t_cle_fall + T.tCLR,
                self._t_ale_fall + T.tAR, self._t_re_rise + T.tREH, self._t_re_fall + T.tRC)
        if after_busy:
            f = max(f, self._t_ready + T.tRR)
        self._apply(f, re_n=0)
        self._t_re_fall = f
        r = max(f + T.tRP, f + T.tREA, self._t_ce_fall + T.tCEA)
        value = self._apply(r)
        self._apply(r, re_n=1)
        self._t_re_rise = r
        return value

    def read_bytes(self, n: int, after_busy: bool = False) -> bytes:
        """``n`` RE# cycles; raises :class:`NandProtocolError` if a byte was not valid."""
        out = bytearray()
        for i in range(n):
            value = self.read_cycle(after_busy=after_busy and i == 0)
            if value is None:
                raise NandProtocolError(f"at {self.t:.1f} ns: the driver sampled no valid "
                                        f"data in read cycle {i}")
            out.append(value)
        return bytes(out)

    def wait_ready(self, t_edge: float, limit_ns: float = 1e12) -> float:
        """Wait tWB after ``t_edge`` (the WE# edge that started the operation), then
        until R/B# is high; returns that time."""
        t = max(self.t, t_edge + self.timing.tWB)
        self._apply(t)
        while not self.rb_n:
            nxt = self.chip.next_event_ns(self.t)
            if nxt is None or nxt - t_edge > limit_ns:
                raise NandProtocolError(f"at {self.t:.1f} ns: R/B# stays low")
            self._apply(nxt)
        self._t_ready = self.t
        return self.t

    # ------------------------------------------------------------------ operations

    def send_address(self, column: int | None, row: int | None) -> None:
        chip = self.chip
        if column is not None:
            for i in range(chip.column_cycles):
                self.latch("address", column >> (8 * i) & 0xFF)
        if row is not None:
            for i in range(chip.row_cycles):
                self.latch("address", row >> (8 * i) & 0xFF)

    def row_address(self, page: int) -> int:
        ppb = self.chip.geometry.pages_per_block
        return (page // ppb) << (ppb - 1).bit_length() | page % ppb

    def _follow(self) -> None:
        if self.follow_mode:
            self.timing = TIMING_MODES[self.chip.timing_mode]

    def reset(self) -> None:
        """RESET (FFh), wait for ready."""
        self.wait_ready(self.latch("command", onfi.CMD_RESET))
        self._follow()
        self._deselect()

    def read_id(self, address: int = onfi.READ_ID_ADDR_JEDEC, n: int | None = None) -> bytes:
        """READ ID (90h) with ``address``; ``n`` bytes (5 for 00h, 4 for 20h)."""
        self.latch("command", onfi.CMD_READ_ID)
        self.latch("address", address)
        if n is None:
            n = 5 if address == onfi.READ_ID_ADDR_JEDEC else 4
        data = self.read_bytes(n)
        self._deselect()
        return data

    def read_parameter_page(self, n: int = 3 * onfi.PARAMETER_PAGE_SIZE) -> bytes:
        """READ PARAMETER PAGE (ECh 00h), wait for ready, ``n`` bytes."""
        self.latch("command", onfi.CMD_READ_PARAMETER_PAGE)
        self.wait_ready(self.latch("address", 0x00))
        data = self.read_bytes(n, after_busy=True)
        self._deselect()
        return data

    def read_status(self) -> int:
        """READ STATUS (70h): the status byte."""
        self.latch("command", onfi.CMD_READ_STATUS)
        value = self.read_bytes(1)[0]
        self._deselect()
        return value

    def set_features(self, address: int, value: bytes) -> None:
        """SET FEATURES (EFh, address, P1..P4), wait for ready."""
        self.latch("command", onfi.CMD_SET_FEATURES)
        self.latch("address", address)
        edge = 0.0
        for b in bytes(value).ljust(4, b"\x00")[:4]:
            edge = self.latch("data", b)
        self.wait_ready(edge)
        self._follow()
        self._deselect()

    def set_timing_mode(self, mode: int) -> None:
        """SET FEATURES 01h to ``mode``; the driver follows it when ``follow_mode``."""
        self.set_features(onfi.FEATURE_TIMING_MODE, bytes([mode, 0, 0, 0]))

    def get_features(self, address: int) -> bytes:
        """GET FEATURES (EEh, address), wait for ready, P1..P4."""
        self.latch("command", onfi.CMD_GET_FEATURES)
        self.wait_ready(self.latch("address", address))
        data = self.read_bytes(4, after_busy=True)
        self._deselect()
        return data

    def erase(self, block: int) -> int:
        """BLOCK ERASE (60h, row, D0h), wait for ready; the status byte."""
        self.latch("command", onfi.CMD_ERASE_1)
        self.send_address(None, self.row_address(block * self.chip.geometry.pages_per_block))
        self.wait_ready(self.latch("command", onfi.CMD_ERASE_2))
        return self.read_status()

    def program(self, page: int, data: bytes, column: int = 0) -> int:
        """PAGE PROGRAM (80h, column, row, data, 10h), wait for ready; the status byte."""
        self.latch("command", onfi.CMD_PROGRAM_1)
        self.send_address(column, self.row_address(page))
        for b in data:
            self.latch("data", b)
        self.wait_ready(self.latch("command", onfi.CMD_PROGRAM_2))
        return self.read_status()

    def read(self, page: int, n: int | None = None, column: int = 0) -> bytes:
        """PAGE READ (00h, column, row, 30h), wait for ready, ``n`` bytes (to the end of
        the page by default)."""
        if n is None:
            n = self.chip.geometry.raw_page_size - column
        self.latch("command", onfi.CMD_READ_1)
        self.send_address(column, self.row_address(page))
        self.wait_ready(self.latch("command", onfi.CMD_READ_2))
        data = self.read_bytes(n, after_busy=True)
        self._deselect()
        return data
