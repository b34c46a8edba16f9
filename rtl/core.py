"""The sampling core: N quadrature decoders, their counters, the any-odometer trigger
and the record builder, wired together.

``arm`` starts a session (cycle 0; ``sd`` and ``enable_mask`` are latched there and
hold for the whole session, counters, sample index, timestamp, QEP flags and error
counts and the IMU packet are cleared, and the counts and illegal transitions of that
clock are dropped). ``arm`` is refused while ``busy`` (records of the previous session
still on their way out), so two sessions' records never mix; the controller waits for
``busy`` low. ``stop`` ends the session: counts and a sample in the stop clock itself
are still taken, none after it; the records already taken drain. Arm wins over a stop
in the same clock. ``sd = 0`` takes no samples. The semantics are those of
:mod:`odoscope.sim.golden`, which is the reference the core is verified against bit for
bit (tests/test_cocotb_core.py), with the decoder latency
:func:`odoscope.rtl.quadrature.latency` between an encoder pin edge and its count.

Ref: paper sec. 2.3.1, Fig. 13 (QEP modules, long and short counters, storage of the
     long counters and the IMU data at every distance-sampling event).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out

from .counters import OdometerCounters
from .quadrature import QuadratureDecoder
from .record_builder import LONG_WIDTH, RecordBuilder
from .trigger import DistanceTrigger

__all__ = ["SamplingCore"]


class SamplingCore(wiring.Component):
    """Generic in ``n_odometers`` (1..16), ``short_width`` (the short counters; Sd up to
    ``2**(short_width-1) - 1`` counts), ``filter_width``, ``error_width`` (the saturating
    illegal-transition counters) and ``buffer_bytes`` (record buffer, see
    :class:`~odoscope.rtl.record_builder.RecordBuilder`). The long counters are 32 bits,
    the width of the record's field (:data:`~odoscope.rtl.record_builder.LONG_WIDTH`).

    Ports: ``enc_a``, ``enc_b`` (N bits each, asynchronous encoder pins); ``arm``,
    ``stop`` (strobes); ``sd``, ``enable_mask``, ``filter_cycles``, ``imu_timeout``
    (configuration); IMU packet inputs; ``records`` (byte stream of packed records);
    ``armed``, ``busy``, ``sample_count``, ``overflow_count``, ``records_written``,
    ``qep_error_flags`` (N sticky), ``qep_error_counts`` (N saturating counters of
    ``error_width`` bits, odometer i in bits ``i*error_width`` up): the illegal
    transitions of the session, cleared at arm and frozen after stop.
    """

    def __init__(self, n_odometers: int = 3, *, short_width: int = 20, filter_width: int = 8,
                 error_width: int = 16, buffer_bytes: int = 1024) -> None:
        if not 1 <= n_odometers <= 16:
            raise ValueError(f"n_odometers must be in 1..16, not {n_odometers}")
        self.n_odometers = n_odometers
        if short_width < 2:
            raise ValueError("short_width must be at least 2")
        self.error_width = error_width
        self.short_width = short_width
        self.filter_width = filter_width
        self.buffer_bytes = buffer_bytes
        n = n_odometers
        super().__init__({
            "enc_a": In(n),
            "enc_b": In(n),
            "arm": In(1),
            "stop": In(1),
            "sd": In(short_width - 1),
            "enable_mask": In(n),
            "filter_cycles": In(filter_width),
            "imu_timeout": In(24),
            "imu_valid": In(1),
            "imu_roll": In(32),
            "imu_pitch": In(32),
            "imu_yaw": In(32),
            "imu_counter": In(16),
            "records": Out(stream.Signature(8)),
            "armed": Out(1),
            "sample_count": Out(32),
            "overflow_count": Out(32),
            "records_written": Out(32),
            "qep_error_flags": Out(n),
            "qep_error_counts": Out(data.ArrayLayout(error_width, n)),
            "busy": Out(1),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        n = self.n_odometers
        sd = Signal.like(self.sd)
        enable_mask = Signal.like(self.enable_mask)
        m.submodules.records = builder = RecordBuilder(n, self.buffer_bytes)
        start = Signal()  # an accepted arm: cycle 0 of a session
        m.d.comb += start.eq(self.arm & ~builder.busy)
        with m.If(start):
            m.d.sync += [self.armed.eq(1), sd.eq(self.sd), enable_mask.eq(self.enable_mask)]
        with m.Elif(self.stop):
            m.d.sync += self.armed.eq(0)

        m.submodules.trigger = trigger = DistanceTrigger(n, self.short_width)
        errors = []
        for i in range(n):
            dec = QuadratureDecoder(self.filter_width, self.error_width)
            cnt = OdometerCounters(LONG_WIDTH, self.short_width)
            m.submodules[f"qep{i}"] = dec
            m.submodules[f"counters{i}"] = cnt
            m.d.comb += [
                dec.a.eq(self.enc_a[i]),
                dec.b.eq(self.enc_b[i]),
                dec.filter_cycles.eq(self.filter_cycles),
                dec.clear.eq(start),
                dec.track_errors.eq(self.armed),
                cnt.count.eq(dec.count),
                cnt.enable.eq(self.armed),
                cnt.arm.eq(start),
                cnt.sample.eq(trigger.sample),
                trigger.short_next[i].eq(cnt.short_next),
                builder.long_next[i].eq(cnt.long_next),
                self.qep_error_flags[i].eq(dec.error_flag),
                self.qep_error_counts[i].eq(dec.error_count),
            ]
            errors.append(dec.error & self.armed)

        m.d.comb += [
            trigger.enable_mask.eq(enable_mask),
            trigger.sd.eq(sd),
            trigger.active.eq(self.armed & ~start),
            builder.arm.eq(start),
            builder.sample.eq(trigger.sample),
            builder.reverse.eq(trigger.reverse),
            builder.mask.eq(trigger.mask),
            builder.qep_error.eq(Cat(*errors).any()),
            builder.imu_valid.eq(self.imu_valid),
            builder.imu_roll.eq(self.imu_roll),
            builder.imu_pitch.eq(self.imu_pitch),
            builder.imu_yaw.eq(self.imu_yaw),
            builder.imu_counter.eq(self.imu_counter),
            builder.imu_timeout.eq(self.imu_timeout),
            self.sample_count.eq(builder.sample_count),
            self.overflow_count.eq(builder.overflow_count),
            self.records_written.eq(builder.records_written),
            self.busy.eq(builder.busy),
        ]
        wiring.connect(m, wiring.flipped(self.records), builder.records)
        return m
