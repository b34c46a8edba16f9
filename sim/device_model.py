"""A reference logger on the serial command link, in pure Python.

:class:`DeviceModel` speaks the link protocol (:mod:`odoscope.host.protocol`,
docs/protocol.md) over a byte interface: :meth:`~DeviceModel.write` takes the bytes the
host sends, :meth:`~DeviceModel.read` gives the bytes of the replies (page replies are
made one page at a time as they are read, so a READ_PAGES of the whole chip costs the
memory of one page). It is the reference the gateware's link is compared with, so every
rule of the specification is here, in the order the specification checks it:

- framing: COBS, TOO_LONG (a frame of more than ``MAX_REQUEST_FRAME`` encoded bytes is
  dropped up to the next 00h, its COBS blocks still followed: one ending inside a block
  is BAD_FRAME, as the gateware's decoder flags it), content shorter than 2 bytes, CRC;
  such frames are answered with ``NO_COMMAND``, tag 0, and change nothing; empty frames
  get no reply;
- the command: UNKNOWN_COMMAND, BAD_LENGTH (command and tag echoed), then the command's
  own errors in the order ``protocol.COMMANDS[c].errors`` lists them
  (:func:`~odoscope.host.protocol.command_state_error`,
  :func:`~odoscope.host.protocol.check_write_config`,
  :func:`~odoscope.host.protocol.read_pages_error`);
- one request at a time: a request is taken when the replies of the previous one are
  all sent; bytes arriving meanwhile are received and at most one complete frame is
  kept (a further one is dropped and counted in :attr:`DeviceModel.dropped_frames`).

Behind the link, the logger's storage is a :class:`odoscope.host.image.FlashImage`
(NAND semantics, factory and grown bad blocks), written as the gateware's page writer
does (docs/nand.md, "Sessions and pages" and "Flash management and faults"): ARM
programs the session header page built from the registers
(:func:`~odoscope.host.protocol.header_from_registers`, session id = its row); records
given to :meth:`DeviceModel.log` (or made by the golden model, :meth:`DeviceModel.log_run`)
fill data pages, a full page being programmed when the next record arrives; STOP
programs the last (flagged) data page and the session-end page. A block is erased just
before its first page is programmed; bad blocks are skipped; the last page of the last
good block is kept for the session end (flash full: later records are lost). READ_PAGES
counts, like the gateware's read-back decoder, the bits the BCH code corrects and the
sectors it cannot (an erased page, every sector with at most t 0 bits, is not decoded).

What takes time on the logger (the start-up scan, the end of a session, an erase) is
instantaneous unless ``instant=False``: then STARTING, FINISHING and ERASING last until
:meth:`DeviceModel.complete` is called, so a test can meet the BUSY and NOT_READY rules.

Ref: docs/protocol.md (generated from host/protocol.py); docs/nand.md (sessions, flash
     management); docs/format.md (pages).
"""

from __future__ import annotations

import collections
from collections.abc import Collection, Iterator

import numpy as np

from odoscope.host import bch
from odoscope.host import protocol as p
from odoscope.host.format import (
    ECC_BYTES,
    ECC_OFFSET,
    ECC_SECTOR_SIZE,
    ECC_SECTORS,
    ECC_T,
    FORMAT_VERSION,
    MT29F4G08ABADA,
    PAGE_DATA_SIZE,
    PAGE_SIZE,
    EndFlag,
    NandGeometry,
    SessionEnd,
    SessionHeader,
    Status,
    records_per_page,
)
from odoscope.host.image import FlashImage, build_data_page, build_end_page, build_header_page

__all__ = ["DeviceModel", "page_ecc_counts"]

_U16 = 0xFFFF
_U32 = 0xFFFFFFFF
#: STATUS counters the model does not produce itself (the IMU's, the UART's); a test sets
#: them in ``counters``. ``qep_errors`` adds to the odometers' counts it models;
#: ``link_overruns`` (UART overruns) adds to the request frames it drops
#: (:attr:`DeviceModel.dropped_frames`).
EXTERNAL_COUNTERS = ("qep_errors", "imu_messages", "imu_bad_checksum", "imu_framing_errors",
                     "imu_overruns", "imu_unknown", "imu_truncated", "imu_oversized",
                     "link_framing_errors", "link_overruns")


def _zero_bits(a: np.ndarray) -> int:
    return int(8 * a.size - np.unpackbits(a).sum())


def page_ecc_counts(page: np.ndarray) -> tuple[int, int]:
    """(corrected bits, uncorrectable sectors) of one page as read (PAGE_SIZE bytes),
    with the reader's rules: a page whose every sector (data and parity bytes) has at
    most ECC_T 0 bits is erased and not decoded (0, 0); else each sector is decoded with
    its stored parity (``host.bch``)."""
    page = np.asarray(page, np.uint8).reshape(PAGE_SIZE)
    main = page[:PAGE_DATA_SIZE].reshape(ECC_SECTORS, ECC_SECTOR_SIZE)
    ecc = page[PAGE_DATA_SIZE + ECC_OFFSET:PAGE_DATA_SIZE + ECC_OFFSET
               + ECC_SECTORS * ECC_BYTES].reshape(ECC_SECTORS, ECC_BYTES)
    if all(_zero_bits(main[k]) + _zero_bits(ecc[k]) <= ECC_T for k in range(ECC_SECTORS)):
        return 0, 0
    _, nerr = bch.decode(np.ascontiguousarray(main), np.ascontiguousarray(ecc))
    return int(nerr[nerr > 0].sum()), int((nerr < 0).sum())


class DeviceModel:
    """The logger as the serial link sees it (see the module docstring).

    ``n_odometers``, ``short_width``, ``filter_width``, ``timeout_width``: the core's
    parameters (they give the register map; ``imu_baud`` is the IMU_BAUD register's
    reset, ``imu_bauds`` its choices: the build's IMU bauds, default all of
    ``IMU_BAUDS``; a WRITE_CONFIG of another baud is refused with OUT_OF_RANGE, as the
    gateware does). ``flash``: the chip (default: an erased
    ``geometry`` chip with ``factory_bad_blocks``); a chip that already holds sessions is
    scanned as the gateware does, and the next session goes after its last written page.
    ``state``: STARTING gives a logger whose scan runs until :meth:`complete`, FAILED one
    whose NAND start-up failed. ``read_errors``: rows whose read ends short
    (FLASH_ERROR).
    """

    def __init__(self, n_odometers: int = 3, *, flash: FlashImage | None = None,
                 geometry: NandGeometry = MT29F4G08ABADA,
                 factory_bad_blocks: Collection[int] = (), clock_hz: int = 50_000_000,
                 firmware_id: int = 0x0D05C0DE, link_baud: int = 921600,
                 imu_baud: int = 460800, imu_bauds: tuple[int, ...] = p.IMU_BAUDS,
                 short_width: int = 20, filter_width: int = 8,
                 timeout_width: int = 24,
                 instant: bool = True, state: p.State = p.State.IDLE,
                 timing_mode: int = 0, manufacturer_id: int = 0x2C, device_id: int = 0xDC,
                 read_errors: Collection[int] = ()) -> None:
        self.registers = p.register_map(n_odometers, short_width=short_width,
                                        filter_width=filter_width,
                                        timeout_width=timeout_width, imu_baud=imu_baud,
                                        imu_bauds=imu_bauds)
        self.values: dict[str, int] = p.config_defaults(self.registers)
        self.n_odometers = n_odometers
        self.flash = flash if flash is not None else FlashImage(geometry, factory_bad_blocks)
        self.geometry = self.flash.geometry
        self.clock_hz, self.firmware_id, self.link_baud = clock_hz, firmware_id, link_baud
        self.timing_mode, self.manufacturer_id, self.device_id = (timing_mode,
                                                                   manufacturer_id, device_id)
        self.instant = instant
        self.read_errors = set(read_errors)
        self.state = p.State(state)
        self._pending_op: str | None = "scan" if self.state is p.State.STARTING else None
        # link
        self._splitter = p.FrameSplitter(p.MAX_REQUEST_FRAME)
        self._frames: collections.deque[bytes | p.ProtocolError] = collections.deque()
        self._out = bytearray()
        self._stream: Iterator[bytes] | None = None
        self.dropped_frames = 0
        self.requests: list[p.Request] = []
        #: Error replies by status (the link_errors counter is their sum, saturating).
        self.errors: collections.Counter[p.Status] = collections.Counter()
        # storage and session
        self.counters = dict.fromkeys(EXTERNAL_COUNTERS, 0)
        self.imu_flags = p.StatusFlag(0)
        self.corrected_bits = 0
        self.uncorrectable_sectors = 0
        self.pages_written = 0
        self.program_failures = 0
        self.erase_failures = 0
        self.append_row = 0
        self.session_flash_full = False
        self.header_written = False
        self.header: SessionHeader | None = None
        #: The end page of the last session stopped (None before).
        self.end: SessionEnd | None = None
        self._fill: list[np.ndarray] = []
        self._reset_session_counters()
        self.session_id = 0
        self.qep_error_counts = [0] * n_odometers
        if self.state is p.State.IDLE:
            self._scan()

    # -- byte interface -----------------------------------------------------------------

    def write(self, data: bytes) -> None:
        """Bytes from the host. A complete frame is handled at once when the link is free;
        while replies are being sent one frame is kept, a further one is dropped."""
        for event in self._splitter.feed_events(data):
            if self._busy_sending() and self._frames:
                self.dropped_frames += 1
                continue
            self._frames.append(event)
            self._serve()

    def read(self, max_bytes: int | None = None) -> bytes:
        """Up to ``max_bytes`` (None: all) reply bytes; b"" when none is waiting. Page
        replies are made as they are read; a kept request is handled once the replies
        before it are read."""
        want = 1 << 62 if max_bytes is None else max_bytes
        out = bytearray()
        while len(out) < want:
            if not self._out:
                if self._stream is not None:
                    frame = next(self._stream, None)
                    if frame is None:
                        self._stream = None
                    else:
                        self._out += frame
                    continue
                if not self._frames:
                    break
                self._serve()
                continue
            take = min(want - len(out), len(self._out))
            out += self._out[:take]
            del self._out[:take]
        return bytes(out)

    def feed(self, data: bytes) -> bytes:
        """:meth:`write` then :meth:`read` everything (for short exchanges)."""
        self.write(data)
        return self.read()

    def _busy_sending(self) -> bool:
        return bool(self._out) or self._stream is not None

    def _serve(self) -> None:
        while self._frames and not self._busy_sending():
            self._out += self._handle(self._frames.popleft())

    # -- requests -----------------------------------------------------------------------

    def _error(self, e: p.ProtocolError) -> bytes:
        self.errors[e.status] += 1
        return e.reply()

    def _handle(self, event: bytes | p.ProtocolError) -> bytes:
        if isinstance(event, p.ProtocolError):
            return self._error(event)
        try:
            request = p.parse_request(p.decode_frame(event, max_body=p.MAX_REQUEST_BODY))
        except p.ProtocolError as e:
            return self._error(e)
        self.requests.append(request)
        c, tag = request.command, request.tag

        def refuse(status: p.Status, data: bytes = b"") -> bytes:
            return self._error(p.ProtocolError(status, status.name, command=c, tag=tag,
                                               data=data))

        if c is p.Command.ERASE_ALL and request.unpack_args()["token"] != p.ERASE_TOKEN:
            return refuse(p.Status.BAD_TOKEN)
        refusal = p.command_state_error(c, self.state, flash_full=self.flash_full)
        if refusal is not None:
            return refuse(refusal)
        if c is p.Command.IDENTIFY:
            return p.encode_reply(c, tag, p.Status.OK, self.identity_bytes())
        if c is p.Command.READ_CONFIG:
            return p.encode_reply(c, tag, p.Status.OK, b"".join(
                self.values[r.name].to_bytes(4, "little") for r in self.registers))
        if c is p.Command.WRITE_CONFIG:
            try:
                writes = p.check_write_config(self.registers, request.args)
            except p.ProtocolError as e:
                return refuse(e.status, e.data)
            for r, value in writes:
                self.values[r.name] = value
            return p.encode_reply(c, tag, p.Status.OK)
        if c is p.Command.ARM:
            self._arm()
            return p.encode_reply(c, tag, p.Status.OK)
        if c is p.Command.STOP:
            self.state = p.State.FINISHING
            self._pending_op = "stop"
            if self.instant:
                self.complete()
            return p.encode_reply(c, tag, p.Status.OK)
        if c is p.Command.STATUS:
            return p.encode_reply(c, tag, p.Status.OK, self.status_bytes())
        if c is p.Command.READ_PAGES:
            a = request.unpack_args()
            bad = p.read_pages_error(a["start_row"], a["count"], self.geometry.pages)
            if bad is not None:
                return refuse(bad)
            self._stream = self._pages(tag, a["start_row"], a["count"])
            return b""
        # ERASE_ALL
        self.state = p.State.ERASING
        self._pending_op = "erase"
        if self.instant:
            self.complete()
        return p.encode_reply(c, tag, p.Status.OK)

    def _pages(self, tag: int, start: int, count: int) -> Iterator[bytes]:
        c = p.Command.READ_PAGES
        for row in range(start, start + count):
            head = row.to_bytes(4, "little")
            if row in self.read_errors:
                self.errors[p.Status.FLASH_ERROR] += 1
                yield p.encode_reply(c, tag, p.Status.FLASH_ERROR, head)
                return
            page = self.flash.page(row)
            fixed, unc = page_ecc_counts(page)
            self.corrected_bits = min(self.corrected_bits + fixed, _U32)
            self.uncorrectable_sectors = min(self.uncorrectable_sectors + unc, _U32)
            yield p.encode_reply(c, tag, p.Status.OK, head + page.tobytes())

    # -- payloads -----------------------------------------------------------------------

    def identity(self) -> dict[str, int]:
        """The IDENTITY fields this logger sends."""
        g = self.geometry
        ready = {p.State.STARTING: p.NandReady.SCANNING,
                 p.State.FAILED: p.NandReady.FAILED}.get(self.state, p.NandReady.READY)
        return {
            "magic": p.IDENTITY_MAGIC, "protocol_version": p.PROTOCOL_VERSION,
            "format_version": FORMAT_VERSION, "firmware_id": self.firmware_id,
            "clock_hz": self.clock_hz, "n_odometers": self.n_odometers,
            "nand_ready": int(ready), "timing_mode": self.timing_mode,
            "manufacturer_id": self.manufacturer_id, "device_id": self.device_id,
            "page_size": g.page_size, "spare_size": g.spare_size,
            "pages_per_block": g.pages_per_block, "blocks": g.blocks,
            "link_baud": self.link_baud, "imu_baud": self.imu_baud,
        }

    @property
    def imu_baud(self) -> int:
        """IDENTITY's ``imu_baud``: the IMU is configured (``imu_flags`` has
        IMU_CONFIGURED) at the IMU_BAUD register's rate (the model's IMU takes a new
        rate at once), else 0."""
        if self.imu_flags & p.StatusFlag.IMU_CONFIGURED:
            return self.values["IMU_BAUD"]
        return 0

    def identity_bytes(self) -> bytes:
        return p.pack(p.IDENTITY, self.identity())

    @property
    def flags(self) -> p.StatusFlag:
        f = self.imu_flags
        if self.flash_full:
            f |= p.StatusFlag.FLASH_FULL
        if self.session_flash_full:
            f |= p.StatusFlag.SESSION_FLASH_FULL
        if self.header_written:
            f |= p.StatusFlag.HEADER_WRITTEN
        if self.counters["qep_errors"] or any(self.qep_error_counts):
            f |= p.StatusFlag.QEP_ERROR
        return f

    def status(self) -> dict[str, int]:
        """The STATUS fields this logger sends now."""
        link_errors = sum(self.errors.values())
        qep = max(self.counters["qep_errors"], sum(self.qep_error_counts))
        out = {
            "state": int(self.state), "flags": int(self.flags),
            "session_id": self.session_id, "samples": self.samples,
            "records": self.records_written, "overflows": self.overflows,
            "lost_records": self.lost_records, "data_pages": self.data_pages,
            "pages_written": self.pages_written, "append_row": self.append_row,
            "bad_blocks": len(self.flash.bad_blocks),
            "program_failures": self.program_failures,
            "erase_failures": self.erase_failures,
            "corrected_bits": self.corrected_bits,
            "uncorrectable_sectors": self.uncorrectable_sectors,
            "qep_errors": qep, "link_errors": link_errors,
            "link_overruns": self.dropped_frames + self.counters["link_overruns"],
        }
        for name in EXTERNAL_COUNTERS:
            out.setdefault(name, self.counters[name])
        for f in p.STATUS.fields:  # counters saturate at their maximum
            if f.name in out:
                out[f.name] = min(int(out[f.name]), (1 << f.bits) - 1)
        return out

    def status_bytes(self) -> bytes:
        return p.pack(p.STATUS, self.status())

    # -- the storage side ---------------------------------------------------------------

    def _good_row(self, row: int) -> int | None:
        """``row``, or page 0 of the next good block when ``row``'s block is bad; None
        when no good block is left."""
        ppb, bad = self.geometry.pages_per_block, self.flash.bad_blocks
        while row < self.geometry.pages and row // ppb in bad:
            row = (row // ppb + 1) * ppb
        return row if row < self.geometry.pages else None

    @property
    def kept_row(self) -> int | None:
        """The last page of the last good block, kept for a session's end page."""
        ppb = self.geometry.pages_per_block
        for block in range(self.geometry.blocks - 1, -1, -1):
            if block not in self.flash.bad_blocks:
                return (block + 1) * ppb - 1
        return None

    @property
    def flash_full(self) -> bool:
        """No page left for data: the next good row is the kept one, or there is none."""
        if self.state in (p.State.STARTING, p.State.FAILED):
            return False
        row = self._good_row(self.append_row)
        return row is None or row == self.kept_row

    def _scan(self) -> None:
        """The start-up scan: the append point after the last written page."""
        self.append_row = self._good_row(self.flash.next_free_row()) or 0
        self.state = p.State.IDLE

    def _program(self, page: np.ndarray, *, end_page: bool = False) -> int | None:
        """Program one page at the append point (erasing its block first when it is
        the block's first page); None when there is no room (the kept row is only for
        an end page)."""
        row = self._good_row(self.append_row)
        if row is None or (row == self.kept_row and not end_page):
            return None
        ppb = self.geometry.pages_per_block
        if row % ppb == 0:
            self.flash.erase(row // ppb)
        self.flash.program(row, page)
        self.pages_written = min(self.pages_written + 1, _U32)
        self.append_row = row + 1
        return row

    def _reset_session_counters(self) -> None:
        self.samples = self.records_written = self.overflows = self.lost_records = 0
        self.data_pages = 0
        self._received = 0
        self._imu_seen = False
        self._last_sample = -1

    def _arm(self) -> None:
        row = self._good_row(self.append_row)
        assert row is not None  # flash_full was checked
        self.header = p.header_from_registers(
            self.registers, self.values, clock_hz=self.clock_hz,
            firmware_id=self.firmware_id, session_id=row)
        self.session_id = row
        self._reset_session_counters()
        self.session_flash_full = False
        self.qep_error_counts = [0] * self.n_odometers
        self._fill = []
        self.header_written = self._program(build_header_page(self.header)) is not None
        self.state = p.State.LOGGING

    def log(self, records: np.ndarray) -> None:
        """Records the core produced in the running session (the record dtype of the
        session's header), in order. Full pages are programmed as the next record
        arrives; records that find no room are lost."""
        if self.state is not p.State.LOGGING or self.header is None:
            raise RuntimeError("log() needs a session in LOGGING (send ARM first)")
        records = np.asarray(records, self.header.record.dtype)
        rpp = records_per_page(self.header.record.size)
        for rec in records:
            index = int(rec["sample_index"])
            if index <= self._last_sample:
                raise ValueError(f"sample_index {index} does not follow "
                                 f"{self._last_sample}")
            self._last_sample = index
            self.samples = min(index + 1, _U32)
            self._received += 1
            self.overflows = min(self.samples - self._received, _U32)
            if not int(rec["status"]) & Status.IMU_STALE:
                self._imu_seen = True
            if self.session_flash_full:
                self.lost_records = min(self.lost_records + 1, _U32)
                continue
            if len(self._fill) == rpp:
                self._write_data_page(last=False)
            if self.session_flash_full:
                self.lost_records = min(self.lost_records + 1, _U32)
                continue
            self._fill.append(rec.copy())

    def log_run(self, stream, imu=None, **kwargs) -> np.ndarray:
        """Run the golden model (:func:`odoscope.sim.golden.run`) of the session's header
        on a count stream (and IMU stream) and :meth:`log` its records; returns them."""
        from odoscope.sim import golden

        if self.header is None or self.state is not p.State.LOGGING:
            raise RuntimeError("log_run() needs a session in LOGGING (send ARM first)")
        records = golden.run(self.header, stream, imu, **kwargs)
        self.log(records)
        return records

    def _write_data_page(self, last: bool) -> None:
        assert self.header is not None
        records = np.array(self._fill, self.header.record.dtype)
        page = build_data_page(self.header, self.data_pages, records, last=last)
        if self._program(page) is None:
            self.session_flash_full = True
            self.lost_records = min(self.lost_records + len(records), _U32)
        else:
            self.data_pages += 1
            self.records_written = min(self.records_written + len(records), _U32)
        self._fill = []

    def _finish(self) -> None:
        """The end beat: the last data page (flagged), then the session-end page."""
        assert self.header is not None
        if self._fill:
            self._write_data_page(last=True)
        flags = (EndFlag.FLASH_FULL if self.session_flash_full else 0) | \
            (EndFlag.IMU_SEEN if self._imu_seen else 0)
        end = SessionEnd(
            session_id=self.session_id, n_odometers=self.n_odometers,
            data_pages=self.data_pages, samples=self.samples,
            records_written=self.records_written, overflow_count=self.overflows,
            lost_records=self.lost_records, end_flags=int(flags),
            qep_error_counts=tuple(min(q, _U16) for q in self.qep_error_counts),
            program_failures=self.program_failures, erase_failures=self.erase_failures,
            bad_blocks=len(self.flash.bad_blocks))
        self._program(build_end_page(end), end_page=True)
        self.end = end

    def _erase_all(self) -> None:
        for block in range(self.geometry.blocks):
            if block not in self.flash.bad_blocks and block * self.geometry.pages_per_block \
                    < self.flash.rows_used():
                self.flash.erase(block)
        self.append_row = self._good_row(0) or 0

    def complete(self) -> None:
        """Finish what takes time on the logger: the start-up scan (STARTING -> IDLE), the
        end of a session (FINISHING -> IDLE), an erase (ERASING -> IDLE)."""
        op, self._pending_op = self._pending_op, None
        if op == "scan":
            self._scan()
        elif op == "stop":
            self._finish()
            self.state = p.State.IDLE
        elif op == "erase":
            self._erase_all()
            self.state = p.State.IDLE

    def fail_startup(self) -> None:
        """The NAND start-up failed: FAILED, the flash never written."""
        self._pending_op = None
        self.state = p.State.FAILED
