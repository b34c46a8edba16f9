"""Record builder: latches one record per sample and streams it out as bytes.

On ``sample`` (from the trigger) it latches, in that same clock: the sample index, the
timestamp (system clock cycles since arm: cycle 0 is the arm clock, the first clock
that can count is 1), the net position, the long counters including this clock's
counts (``long_next``), the trigger mask, the status flags and the latest IMU packet.
The record is packed with :func:`odoscope.rtl.layout.record_struct`, derived from the
host's declaration, into a FIFO of whole records; a serialiser sends each record as
``record_size`` bytes, least significant first, on a valid/ready byte stream.

Status (``odoscope.host.format.Status``):

- REVERSE: the sample was triggered by reverse travel;
- QEP_ERROR: a decoder flagged an illegal transition in this clock or since the
  previous sample;
- IMU_STALE: no IMU packet yet, or the latest is more than ``imu_timeout`` clocks old;
- OVERFLOW: the FIFO was full at an earlier sample since the last record written, so
  that sample was dropped (its index is skipped; ``overflow_count`` counts drops).

IMU: ``imu_valid`` marks the clock in which a new packet (``imu_roll``, ``imu_pitch``,
``imu_yaw`` raw float32 bits, ``imu_counter``) is complete; it is visible to samples
from the next clock on. ``imu_fresh`` is 1 in the first sample after a new packet.
Until the IMU receiver exists the core drives ``imu_valid`` low, so records say stale.
"""

from __future__ import annotations

from amaranth.hdl import Module, Signal, signed
from amaranth.lib import data, stream, wiring
from amaranth.lib.fifo import SyncFIFOBuffered
from amaranth.lib.wiring import In, Out

from odoscope.host.format import Status

from .layout import record_struct

__all__ = ["RecordBuilder"]


class RecordBuilder(wiring.Component):
    """Ports: ``arm``, ``sample``, ``reverse``, ``mask``, ``long_next`` (array of N),
    ``qep_error``, IMU inputs, ``imu_timeout``; ``records`` (byte stream out),
    ``overflow_count``, ``sample_count``, ``records_written``."""

    def __init__(self, n_odometers: int, long_width: int = 32, fifo_depth: int = 16,
                 timeout_width: int = 24) -> None:
        if long_width > 32:
            raise ValueError("the record holds 32-bit long counters: long_width <= 32")
        if fifo_depth < 2:
            raise ValueError("fifo_depth must be at least 2")
        self.n_odometers = n_odometers
        self.layout = record_struct(n_odometers)
        self.record_bytes = self.layout.size // 8
        self.fifo_depth = fifo_depth
        super().__init__({
            "arm": In(1),
            "sample": In(1),
            "reverse": In(1),
            "mask": In(n_odometers),
            "long_next": In(signed(long_width)).array(n_odometers),
            "qep_error": In(1),
            "imu_valid": In(1),
            "imu_roll": In(32),
            "imu_pitch": In(32),
            "imu_yaw": In(32),
            "imu_counter": In(16),
            "imu_timeout": In(timeout_width),
            "records": Out(stream.Signature(8)),
            "overflow_count": Out(32),
            "sample_count": Out(32),
            "records_written": Out(32),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        st = Status
        m.submodules.fifo = fifo = SyncFIFOBuffered(width=self.layout.size,
                                                    depth=self.fifo_depth)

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

        # latest IMU packet, its age and whether it is newer than the last sample
        imu = Signal(data.StructLayout({"roll": 32, "pitch": 32, "yaw": 32, "counter": 16}))
        have_imu = Signal()
        imu_new = Signal()
        age = Signal(len(self.imu_timeout) + 1)
        with m.If(self.imu_valid):
            m.d.sync += [imu.roll.eq(self.imu_roll), imu.pitch.eq(self.imu_pitch),
                         imu.yaw.eq(self.imu_yaw), imu.counter.eq(self.imu_counter),
                         have_imu.eq(1), imu_new.eq(1), age.eq(1)]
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

        m.d.comb += fifo.w_data.eq(rec)
        with m.If(self.sample & ~self.arm):
            m.d.comb += fifo.w_en.eq(1)
            m.d.sync += [self.sample_count.eq(self.sample_count + 1),
                         position.eq(next_position), qep_pending.eq(0)]
            with m.If(~self.imu_valid):
                m.d.sync += imu_new.eq(0)
            with m.If(fifo.w_rdy):
                m.d.sync += [overflow_pending.eq(0),
                             self.records_written.eq(self.records_written + 1)]
            with m.Else():
                m.d.sync += [overflow_pending.eq(1),
                             self.overflow_count.eq(self.overflow_count + 1)]
        with m.Elif(self.qep_error & ~self.arm):
            m.d.sync += qep_pending.eq(1)

        # serialiser: one record at a time, least significant byte first
        shift = Signal(self.layout.size)
        left = Signal(range(self.record_bytes + 1))
        m.d.comb += [self.records.payload.eq(shift[:8]), self.records.valid.eq(left != 0)]
        with m.If(left == 0):
            m.d.comb += fifo.r_en.eq(1)
            with m.If(fifo.r_rdy):
                m.d.sync += [shift.eq(fifo.r_data), left.eq(self.record_bytes)]
        with m.Elif(self.records.ready):
            m.d.sync += [shift.eq(shift >> 8), left.eq(left - 1)]
        return m
