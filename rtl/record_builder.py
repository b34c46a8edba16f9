"""Record builder: latches one record per sample and streams it out as bytes.

On ``sample`` (from the trigger) it latches, in that same clock: the sample index, the
timestamp (system clock cycles since arm: cycle 0 is the arm clock, the first clock
that can count is 1), the net position, the long counters including this clock's
counts (``long_next``), the trigger mask, the status flags and the latest IMU packet.
The record is packed with :func:`odoscope.rtl.layout.record_struct`, derived from the
host's declaration, and goes out as ``record_size`` bytes, least significant first, on
a valid/ready stream that marks the last byte of each record and the end of the
session (below).

Buffering: a record is latched into a holding register; from there a mover copies it
into a shift register and writes it into a 32-bit FIFO (``buffer_bytes``, block RAM),
one word per clock, but only once the FIFO has room for the whole record, so the FIFO
always holds whole records and the mover never stalls; a serialiser sends the FIFO's
words as bytes. The buffer holds ``buffer_bytes // record_size`` records plus the held
one. Sustained, the byte stream takes one record every ``record_size`` clocks (48 for 3
odometers, 100 for 16) when ``ready`` stays high; faster sampling fills the buffer,
bursts included, and then drops: a sample is kept when the holding register is empty or
is being moved out in that very clock, else dropped (:class:`odoscope.sim.golden.RecordBuffer`
models this buffer clock by clock for a given reader). A record-wide FIFO of the same
depth would cost one block RAM per 16 bits of record width (24 on iCE40 for 3
odometers).

Status (``odoscope.host.format.Status``):

- REVERSE: the sample was triggered by reverse travel;
- QEP_ERROR: a decoder flagged an illegal transition after the previous record's clock
  and up to this one (errors at a dropped sample are carried to the next record);
- IMU_STALE: no IMU packet in this session yet, or the latest is more than
  ``imu_timeout`` clocks old;
- OVERFLOW: a sample since the previous record found the holding register still
  occupied (the buffer was full) and was dropped: its index is skipped and
  ``overflow_count`` counts it. A drop after the last record of a session shows only in
  ``overflow_count``.

IMU: ``imu`` is a stream of :func:`odoscope.rtl.layout.imu_struct` packets (``roll``,
``pitch``, ``yaw`` raw float32 bits, ``counter``), ``imu.valid`` high in the clock in
which a packet is complete; the builder always accepts (``imu.ready`` is 1). A packet
is visible to samples from the next clock on. ``imu_fresh`` is 1 in the first record
after a new packet. Arm forgets the packet of the previous session (unless one
completes in the arm clock itself). The IMU stream is an input of the core: until the
IMU receiver drives it, tie ``imu.valid`` low and every record says IMU_STALE.

Record stream: ``records`` carries :data:`odoscope.rtl.layout.RECORD_BEAT` beats. A
record is ``record_size`` beats with ``end = 0``, least significant byte first, and
``last = 1`` on its final byte only. ``stop`` (the core's accepted stop) ends the
session: once every record latched up to and including the stop clock has been sent,
one end beat follows (``end = 1``, ``last = 0``, ``data = 0``); it is the session's
last beat. Once ``valid`` is high, the beat stays on the stream until it is taken.

``busy``: a record is still on its way out (held, being moved, in the FIFO or in the
serialiser) or the end beat has not been taken yet. The core refuses ``arm`` while
busy, so records of two sessions never mix, every session's end beat comes before the
next session's first record, and ``records_written`` always counts the records of the
session being read.
"""

from __future__ import annotations

from amaranth.hdl import Module, Mux, Signal, signed
from amaranth.lib import stream, wiring
from amaranth.lib.fifo import SyncFIFOBuffered
from amaranth.lib.wiring import In, Out

from odoscope.host.format import Status

from .core_interface import MAX_ODOMETERS, check_int
from .layout import RECORD_BEAT, imu_struct, record_struct

__all__ = ["LONG_WIDTH", "MAX_BUFFER_BYTES", "RecordBuilder", "check_buffer_bytes"]

#: Width of the long counters: the record's ``long`` field (i32). The host unwraps the
#: counters modulo 2**32 between records, so a narrower hardware counter would need its
#: width in the session header; the long counter is therefore fixed at the record's.
LONG_WIDTH = 32

#: The largest record buffer (bytes).
MAX_BUFFER_BYTES = 1 << 16


def check_buffer_bytes(buffer_bytes, record_bytes: int) -> int:
    """``buffer_bytes`` if it is a multiple of 4 from ``record_bytes`` up to
    :data:`MAX_BUFFER_BYTES`, else ValueError."""
    if (isinstance(buffer_bytes, bool) or not isinstance(buffer_bytes, int)
            or not record_bytes <= buffer_bytes <= MAX_BUFFER_BYTES or buffer_bytes % 4):
        raise ValueError(f"buffer_bytes must be a multiple of 4 in {record_bytes}.."
                         f"{MAX_BUFFER_BYTES} (at least one record), not {buffer_bytes!r}")
    return buffer_bytes


class RecordBuilder(wiring.Component):
    """Parameters: ``n_odometers`` (1..16), ``buffer_bytes`` (a multiple of 4 from one
    record up to :data:`MAX_BUFFER_BYTES`), ``timeout_width`` (1..32, bits of
    ``imu_timeout``).

    Ports: ``arm``, ``stop``, ``sample``, ``reverse``, ``mask``, ``long_next`` (array of
    N), ``qep_error``, ``imu`` (stream in), ``imu_timeout``; ``records`` (stream of
    :data:`~odoscope.rtl.layout.RECORD_BEAT` out), ``overflow_count``, ``sample_count``,
    ``records_written``, ``busy``. ``arm`` must not be raised while ``busy``, nor
    together with ``stop`` (the core guarantees both)."""

    def __init__(self, n_odometers: int, buffer_bytes: int = 1024,
                 timeout_width: int = 24) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.layout = record_struct(n_odometers)
        self.record_bytes = self.layout.size // 8
        assert self.record_bytes % 4 == 0
        self.buffer_bytes = check_buffer_bytes(buffer_bytes, self.record_bytes)
        self.timeout_width = check_int("timeout_width", timeout_width, 1, 32)
        super().__init__({
            "arm": In(1),
            "stop": In(1),
            "sample": In(1),
            "reverse": In(1),
            "mask": In(n_odometers),
            "long_next": In(signed(LONG_WIDTH)).array(n_odometers),
            "qep_error": In(1),
            "imu": In(stream.Signature(imu_struct())),
            "imu_timeout": In(timeout_width),
            "records": Out(stream.Signature(RECORD_BEAT)),
            "overflow_count": Out(32),
            "sample_count": Out(32),
            "records_written": Out(32),
            "busy": Out(1),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        st = Status
        words = self.buffer_bytes // 4
        record_words = self.record_bytes // 4
        m.submodules.fifo = fifo = SyncFIFOBuffered(width=32, depth=words)

        timestamp = Signal(64)
        position = Signal(signed(32))
        qep_pending = Signal()
        overflow_pending = Signal()
        with m.If(self.arm):
            m.d.sync += [timestamp.eq(1), position.eq(0), self.sample_count.eq(0),
                         qep_pending.eq(0), overflow_pending.eq(0),
                         self.overflow_count.eq(0), self.records_written.eq(0)]
        with m.Else():
            m.d.sync += timestamp.eq(timestamp + 1)

        # latest IMU packet, its age and whether it is newer than the last record; a
        # session starts without one (arm forgets the packet unless one completes then)
        imu = Signal(imu_struct())
        have_imu = Signal()
        imu_new = Signal()
        age = Signal(len(self.imu_timeout) + 1)
        m.d.comb += self.imu.ready.eq(1)
        with m.If(self.imu.valid):
            m.d.sync += [imu.eq(self.imu.payload), have_imu.eq(1), imu_new.eq(1), age.eq(1)]
        with m.Elif(self.arm):
            m.d.sync += [imu.eq(0), have_imu.eq(0), imu_new.eq(0), age.eq(0)]
        with m.Elif(~age.all()):
            m.d.sync += age.eq(age + 1)
        stale = ~have_imu | (age > self.imu_timeout)

        rec = Signal(self.layout)
        next_position = Signal(signed(32))
        m.d.comb += next_position.eq(position + 1 - 2 * self.reverse)
        status = Signal(16)
        m.d.comb += status.eq(
            (self.reverse * int(st.REVERSE)) | ((qep_pending | self.qep_error) * int(st.QEP_ERROR))
            | (stale * int(st.IMU_STALE)) | (overflow_pending * int(st.OVERFLOW)))
        m.d.comb += [
            rec.sample_index.eq(self.sample_count),
            rec.status.eq(status),
            rec.trigger_mask.eq(self.mask),
            rec.timestamp.eq(timestamp),
            rec.position.eq(next_position),
            rec.imu_roll.eq(imu.roll),
            rec.imu_pitch.eq(imu.pitch),
            rec.imu_yaw.eq(imu.yaw),
            rec.imu_counter.eq(imu.counter),
            rec.imu_fresh.eq(imu_new),
            rec.reserved.eq(0),
        ]
        for i in range(self.n_odometers):
            m.d.comb += rec.long[i].eq(self.long_next[i])

        # holding register -> shift register -> word FIFO
        held = Signal(self.layout)
        held_full = Signal()
        shift = Signal(self.layout.size)
        left = Signal(range(record_words + 1))
        move = Signal()  # the held record goes to the shift register in this clock
        m.d.comb += move.eq(held_full & (left == 0) & (fifo.w_level <= words - record_words))
        with m.If(move):
            m.d.sync += [shift.eq(held), left.eq(record_words), held_full.eq(0)]
        with m.Elif(left != 0):
            m.d.sync += [shift.eq(shift >> 32), left.eq(left - 1)]
        m.d.comb += [fifo.w_data.eq(shift[:32]), fifo.w_en.eq(left != 0)]

        with m.If(self.sample & ~self.arm):
            m.d.sync += [self.sample_count.eq(self.sample_count + 1),
                         position.eq(next_position)]
            with m.If(~held_full | move):
                m.d.sync += [held.eq(rec), held_full.eq(1), overflow_pending.eq(0),
                             qep_pending.eq(0),
                             self.records_written.eq(self.records_written + 1)]
                with m.If(~self.imu.valid):
                    m.d.sync += imu_new.eq(0)
            with m.Else():
                # dropped: what it would have reported goes to the next record
                m.d.sync += [overflow_pending.eq(1), qep_pending.eq(qep_pending | self.qep_error),
                             self.overflow_count.eq(self.overflow_count + 1)]
        with m.Elif(self.qep_error & ~self.arm):
            m.d.sync += qep_pending.eq(1)

        # word FIFO -> bytes, least significant first, no bubble between words; the
        # words of a record are counted to mark its last byte
        word = Signal(32)
        word_left = Signal(range(5))
        word_index = Signal(range(record_words))  # of the next word loaded
        word_is_last = Signal()  # the word being sent is its record's last
        take = Signal()  # the serialiser can load a word in this clock
        m.d.comb += [
            take.eq((word_left == 0) | ((word_left == 1) & self.records.ready)),
            fifo.r_en.eq(take),
        ]
        with m.If(take & fifo.r_rdy):
            m.d.sync += [word.eq(fifo.r_data), word_left.eq(4),
                         word_is_last.eq(word_index == record_words - 1),
                         word_index.eq(Mux(word_index == record_words - 1, 0,
                                           word_index + 1))]
        with m.Elif(take):
            m.d.sync += [word.eq(0), word_left.eq(0)]
        with m.Elif(self.records.ready):
            m.d.sync += [word.eq(word >> 8), word_left.eq(word_left - 1)]

        # end of session: one end beat once every record of the session has gone out
        end_pending = Signal()  # stop seen, the end beat not taken yet
        pipeline_empty = Signal()
        m.d.comb += pipeline_empty.eq(~held_full & (left == 0) & (fifo.r_level == 0))
        end_beat = Signal()
        m.d.comb += end_beat.eq(end_pending & pipeline_empty & (word_left == 0))
        with m.If(self.stop):
            m.d.sync += end_pending.eq(1)
        with m.Elif(end_beat & self.records.ready):
            m.d.sync += end_pending.eq(0)

        m.d.comb += [
            self.records.payload.data.eq(word[:8]),
            self.records.payload.last.eq(word_is_last & (word_left == 1)),
            self.records.payload.end.eq(end_beat),
            self.records.valid.eq((word_left != 0) | end_beat),
            self.busy.eq(~pipeline_empty | (word_left != 0) | end_pending),
        ]
        return m
