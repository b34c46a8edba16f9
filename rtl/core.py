"""The sampling core: N quadrature decoders, their counters, the any-odometer trigger
and the record builder, wired together.

``control.arm`` starts a session (cycle 0; ``sd`` and ``enable_mask`` are latched there
and hold for the whole session, counters, sample index, timestamp, QEP flags and error
counts and the IMU packet are cleared, and the counts and illegal transitions of that
clock are dropped). Arm is accepted only when the core is idle: it is refused while a
session is armed (stop it first) and while ``busy`` (records of the previous session, or
its end beat, still on their way out), so two sessions' records never mix and every
session ends with its end beat; the controller waits for ``busy`` low. ``control.stop``
ends the session: counts and a sample in the stop clock itself are still taken, none
after it; the records already taken drain, then the end beat. A stop while disarmed does
nothing. ``sd = 0`` takes no samples. The semantics are those of
:mod:`odoscope.sim.golden`, which is the reference the core is verified against bit for
bit (tests/test_cocotb_core.py), with the decoder latency
:func:`odoscope.rtl.quadrature.latency` between an encoder pin edge and its count.

Ref: paper sec. 2.3.1, Fig. 13 (QEP modules, long and short counters, storage of the
     long counters and the IMU data at every distance-sampling event).
"""

from __future__ import annotations

from amaranth.hdl import Cat, Module, Signal
from amaranth.lib import stream, wiring
from amaranth.lib.wiring import In, Out

from .core_interface import MAX_ODOMETERS, CoreControlSignature, CoreStatusSignature, check_int
from .counters import OdometerCounters
from .layout import RECORD_BEAT, imu_struct, record_struct
from .quadrature import QuadratureDecoder
from .record_builder import LONG_WIDTH, RecordBuilder, check_buffer_bytes
from .trigger import DistanceTrigger

__all__ = ["SamplingCore"]


class SamplingCore(wiring.Component):
    """Generic in ``n_odometers`` (1..16), ``short_width`` (2..32, the short counters; Sd
    up to ``2**(short_width-1) - 1`` counts), ``filter_width`` (1..16), ``error_width``
    (1..32, the saturating illegal-transition counters), ``buffer_bytes`` (record buffer,
    see :class:`~odoscope.rtl.record_builder.RecordBuilder`) and ``timeout_width`` (1..32,
    bits of ``imu_timeout``). The long counters are 32 bits, the width of the record's
    field (:data:`~odoscope.rtl.record_builder.LONG_WIDTH`).

    Members:

    - ``enc_a``, ``enc_b``: N bits each, asynchronous encoder pins;
    - ``control``: ``In(CoreControlSignature)``: ``arm``, ``stop`` (strobes), ``sd``,
      ``enable_mask`` (latched at arm), ``filter_cycles``, ``imu_timeout``;
    - ``imu``: ``In(stream.Signature(imu_struct()))``, valid in the clock a packet
      completes, always accepted (``imu.ready`` is 1);
    - ``records``: ``Out(stream.Signature(RECORD_BEAT))``: record bytes with ``last`` on
      each record's final byte, and one ``end`` beat after stop once every record of the
      session has gone out;
    - ``status``: ``Out(CoreStatusSignature)``: ``armed``, ``busy``, ``sample_count``,
      ``overflow_count``, ``records_written``, ``qep_error_flags``, ``qep_error_counts``.
    """

    def __init__(self, n_odometers: int = 3, *, short_width: int = 20, filter_width: int = 8,
                 error_width: int = 16, buffer_bytes: int = 1024,
                 timeout_width: int = 24) -> None:
        self.n_odometers = check_int("n_odometers", n_odometers, 1, MAX_ODOMETERS)
        self.short_width = check_int("short_width", short_width, 2, 32)
        self.filter_width = check_int("filter_width", filter_width, 1, 16)
        self.error_width = check_int("error_width", error_width, 1, 32)
        self.timeout_width = check_int("timeout_width", timeout_width, 1, 32)
        self.buffer_bytes = check_buffer_bytes(buffer_bytes,
                                               record_struct(n_odometers).size // 8)
        n = n_odometers
        super().__init__({
            "enc_a": In(n),
            "enc_b": In(n),
            "control": In(CoreControlSignature(n, short_width=short_width,
                                               filter_width=filter_width,
                                               timeout_width=timeout_width)),
            "imu": In(stream.Signature(imu_struct())),
            "records": Out(stream.Signature(RECORD_BEAT)),
            "status": Out(CoreStatusSignature(n, error_width=error_width)),
        })

    def elaborate(self, platform) -> Module:
        m = Module()
        n = self.n_odometers
        control, status = self.control, self.status
        sd = Signal.like(control.sd)
        enable_mask = Signal.like(control.enable_mask)
        m.submodules.records = builder = RecordBuilder(n, self.buffer_bytes, self.timeout_width)
        start = Signal()  # an accepted arm: cycle 0 of a session
        end = Signal()  # an accepted stop: the last clock of a session
        m.d.comb += [start.eq(control.arm & ~status.armed & ~builder.busy),
                     end.eq(control.stop & status.armed)]
        with m.If(start):
            m.d.sync += [status.armed.eq(1), sd.eq(control.sd),
                         enable_mask.eq(control.enable_mask)]
        with m.Elif(end):
            m.d.sync += status.armed.eq(0)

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
                dec.filter_cycles.eq(control.filter_cycles),
                dec.clear.eq(start),
                dec.track_errors.eq(status.armed),
                cnt.count.eq(dec.count),
                cnt.enable.eq(status.armed),
                cnt.arm.eq(start),
                cnt.sample.eq(trigger.sample),
                trigger.short_next[i].eq(cnt.short_next),
                builder.long_next[i].eq(cnt.long_next),
                status.qep_error_flags[i].eq(dec.error_flag),
                status.qep_error_counts[i].eq(dec.error_count),
            ]
            errors.append(dec.error & status.armed)

        m.d.comb += [
            trigger.enable_mask.eq(enable_mask),
            trigger.sd.eq(sd),
            trigger.active.eq(status.armed),
            builder.arm.eq(start),
            builder.stop.eq(end),
            builder.sample.eq(trigger.sample),
            builder.reverse.eq(trigger.reverse),
            builder.mask.eq(trigger.mask),
            builder.qep_error.eq(Cat(*errors).any()),
            builder.imu_timeout.eq(control.imu_timeout),
            status.sample_count.eq(builder.sample_count),
            status.overflow_count.eq(builder.overflow_count),
            status.records_written.eq(builder.records_written),
            status.busy.eq(builder.busy),
        ]
        wiring.connect(m, wiring.flipped(self.imu), builder.imu)
        wiring.connect(m, wiring.flipped(self.records), builder.records)
        return m
