"""Golden model of the data-acquisition gateware: count streams in, records and pages out.

This is the reference the RTL is compared with, bit for bit. It takes the counts the
quadrature decoders deliver (a :class:`~odoscope.sim.streams.CountStream`, exact to
the clock cycle) and the IMU packets (an :class:`~odoscope.sim.streams.ImuStream`) and
returns exactly the records, and with :func:`pages` the data pages, that the
gateware writes.

Semantics (shared with ``odoscope.rtl``; paper sec. 2.3.1, Fig. 14):

Every odometer i has a long counter ``L_i`` (signed, 32 bits, two's complement wrap)
and a short counter ``S_i``. Arm is cycle 0, where all counters are 0. In every clock
cycle t, with ``d_i(t)`` in {-1, 0, +1} the count odometer i's decoder delivers in t:

1. ``L_i <- L_i + d_i(t)`` for every odometer, enabled or not. No count is ever lost.
2. ``c_i = S_i + d_i(t)`` (the candidate short count, including this cycle's count).
3. forward = some enabled odometer has ``c_i = +Sd``; reverse = some enabled odometer
   has ``c_i = -Sd``. (Counts arrive at most one per cycle and S is reset at +-Sd,
   so ``|c_i| <= Sd`` and "reaches or exceeds" is "equals": the paper's overshoot can
   only exist between odometers, and it is discarded.)
4. If forward or reverse, a sample is taken in cycle t: one record, whatever the
   number of odometers that reached +-Sd in t. It holds the long counters including
   the counts of cycle t, ``timestamp = t``, ``trigger_mask`` = the enabled odometers
   with ``|c_i| = Sd``, ``position`` incremented when forward, else decremented with
   ``Status.REVERSE`` set (forward wins if both happen in one cycle). Every short
   counter is then reset: ``S_i <- 0``. A count that arrives in the triggering cycle on
   any odometer is part of the interval that ends there: it is in the latched long
   counter and is discarded from the short counter (it does not carry over).
5. Otherwise ``S_i <- c_i``.

Reverse travel therefore needs Sd counts of net backward motion since the last sample
to produce a (REVERSE) sample; back-and-forth jitter below Sd produces none, and
``position x Sd`` (the paper's CntS) follows the net forward progress. Disabled
odometers (``enable_mask``) count in their long counters but never trigger.

``Status.QEP_ERROR`` is set in a record when a decoder flagged an illegal transition
in a cycle after the previous sample and up to and including this one
(``qep_error_cycles``: the cycles in which any decoder's error strobe fired). Like its
counts, the errors of the arm cycle 0 and before belong to no session and are ignored.

IMU fields: a packet that completed in cycle c >= 0 is visible to samples taken in
cycles > c (packets before arm are forgotten). A record holds the latest visible
packet; ``imu_fresh`` is 1 if that packet is newer than the one in the previous record.
``Status.IMU_STALE`` is set when no packet is visible yet (the IMU fields are then 0)
or when the latest is more than ``imu_timeout_cycles`` old (the fields keep the last
packet).

The trigger recursion is sequential by nature (each sample depends on where the last
one reset the short counters); the model runs one scalar step per sample with
O(log steps) numpy look-ups per odometer, and everything else vectorised.

Record buffer and drops (:class:`RecordBuffer`, :meth:`GoldenModel.run_buffered`):
:meth:`GoldenModel.run` is the record stream of a reader that keeps up. Which samples
the gateware drops depends on its record buffer and on the reader's ``ready`` in every
clock, so the drop rule is a clock-by-clock model of that buffer, given the reader's
``ready`` per cycle since arm (``ready[t]`` is what the buffer sees in cycle t; after
the end of the array the reader is ready). A sample in cycle t is kept when the holding
register is empty in t or its record moves on to the FIFO in t (the mover is idle and
the FIFO has room for a whole record); otherwise it is dropped. Its sample index,
position and long counters are not lost: the next kept record carries ``OVERFLOW``,
``QEP_ERROR`` when an illegal transition happened since the previous kept record, and
``imu_fresh`` when a packet arrived since then. Drops after the last kept record of a
session show only in the overflow count.
"""

# Ref: paper sec. 2.3.1 and Fig. 14 (equal-distance sampling, long and short counters).

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odoscope.host.format import SessionHeader, Status
from odoscope.host.image import pack_data_pages

from .streams import CountStream, ImuStream

__all__ = ["BufferedSession", "GoldenModel", "RecordBuffer", "pages", "run", "run_buffered"]

_NEVER = np.iinfo(np.int64).max


class _Odometer:
    """Level function of one odometer's count stream, with first-passage queries."""

    def __init__(self, n: np.ndarray, period: int) -> None:
        self.n = n.astype(np.int64)
        self.a = np.abs(self.n)
        self.p = period
        b = np.zeros(len(n) + 1, np.int64)
        np.cumsum(self.n, out=b[1:])
        self.b = b  # level at each step boundary (cycle j * period)
        ends = b[1:]
        self.prefix_max = np.maximum.accumulate(ends)  # max(b[1..j+1])
        self.prefix_min = np.minimum.accumulate(ends)
        self.suffix_max = np.maximum.accumulate(ends[::-1])[::-1]  # max(b[j+1..])
        self.suffix_min = np.minimum.accumulate(ends[::-1])[::-1]
        self.steps = len(n)

    def level(self, t: int) -> int:
        """Level after the counts of cycle t."""
        if t <= 0:
            return 0
        j = (t - 1) // self.p
        if j >= self.steps:
            return int(self.b[-1])
        a = int(self.a[j])
        k = (t - j * self.p) * a // self.p
        return int(self.b[j]) + (k if self.n[j] > 0 else -k)

    def levels(self, t: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`level` for cycles t >= 1 within the stream."""
        j = np.minimum((t - 1) // self.p, self.steps - 1)
        k = np.minimum(t - j * self.p, self.p) * self.a[j] // self.p
        return self.b[j] + np.sign(self.n[j]) * k

    def _cycle_in_step(self, j: int, v: int) -> int:
        k = abs(v - int(self.b[j]))
        a = int(self.a[j])
        return j * self.p + (k * self.p + a - 1) // a

    def first_reach(self, t0: int, v: int, up: bool) -> int:
        """First cycle > t0 in which the level becomes v, given level(t0) is on the
        other side of v (below it if ``up``). ``_NEVER`` if it never does."""
        j0 = max(t0 - 1, 0) // self.p if t0 > 0 else 0
        if j0 >= self.steps:
            return _NEVER
        if up:
            if self.suffix_max[j0] < v:
                return _NEVER
            if j0 == 0 or self.prefix_max[j0 - 1] < v:
                j = int(np.searchsorted(self.prefix_max, v, "left"))
            else:
                j = j0 + self._scan(self.b[j0 + 1 :] >= v)
        else:
            if self.suffix_min[j0] > v:
                return _NEVER
            if j0 == 0 or self.prefix_min[j0 - 1] > v:
                j = int(np.searchsorted(-self.prefix_min, -v, "left"))
            else:
                j = j0 + self._scan(self.b[j0 + 1 :] <= v)
        return self._cycle_in_step(j, v)

    @staticmethod
    def _scan(hit: np.ndarray) -> int:
        return int(np.argmax(hit))


class GoldenModel:
    """The gateware's sampling behaviour for one session (see the module docstring).

    ``imu_timeout_cycles`` defaults to 10 ms of the header's clock (four MTi-30
    periods at 400 Hz).
    """

    def __init__(self, header: SessionHeader, imu_timeout_cycles: int | None = None) -> None:
        self.header = header
        self.imu_timeout_cycles = (header.clock_hz // 100 if imu_timeout_cycles is None
                                   else imu_timeout_cycles)

    def trigger_cycles(self, stream: CountStream) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                           list[_Odometer]]:
        """The sampling events of ``stream``: (cycle, trigger mask, forward flag), and the
        per-odometer level functions."""
        h = self.header
        if stream.n_odometers != h.n_odometers:
            raise ValueError(f"the stream has {stream.n_odometers} odometers, the session "
                             f"{h.n_odometers}")
        sd = h.sampling_distance
        odos = [_Odometer(stream.counts[:, i], stream.period_cycles)
                for i in range(h.n_odometers)]
        enabled = [i for i in range(h.n_odometers) if h.enable_mask >> i & 1]
        cycles, masks, forward = [], [], []
        t = 0
        base = {i: 0 for i in enabled}
        while True:
            best, mask, fwd = _NEVER, 0, False
            for i in enabled:
                o, b = odos[i], base[i]
                up = o.first_reach(t, b + sd, True)
                down = o.first_reach(t, b - sd, False)
                c = min(up, down)
                if c < best:
                    best, mask, fwd = c, 1 << i, up == c
                elif c == best and c != _NEVER:
                    mask |= 1 << i
                    fwd = fwd or up == c
            if best == _NEVER:
                break
            t = best
            cycles.append(t)
            masks.append(mask)
            forward.append(fwd)
            for i in enabled:
                base[i] = odos[i].level(t)
        return (np.array(cycles, np.int64), np.array(masks, np.uint16),
                np.array(forward, bool), odos)

    def run(self, stream: CountStream, imu: ImuStream | None = None,
            qep_error_cycles: np.ndarray | None = None) -> np.ndarray:
        """All records the gateware writes for ``stream`` and ``imu``, in order."""
        h = self.header
        cycles, masks, forward, odos = self.trigger_cycles(stream)
        rec = np.zeros(len(cycles), h.record.dtype)
        rec["sample_index"] = np.arange(len(cycles))
        rec["timestamp"] = cycles
        rec["trigger_mask"] = masks
        rec["position"] = np.cumsum(np.where(forward, 1, -1)).astype(np.int32)
        status = np.where(forward, 0, int(Status.REVERSE)).astype(np.uint16)
        if len(cycles):
            longs = np.stack([o.levels(cycles) for o in odos], axis=1)
            rec["long"] = (longs & 0xFFFFFFFF).astype(np.uint32).view(np.int32)
        status |= self._imu_fields(rec, cycles, imu)
        if qep_error_cycles is not None and len(qep_error_cycles) and len(cycles):
            errors = np.sort(np.asarray(qep_error_cycles, np.int64))
            errors = errors[errors > 0]
            upto = np.searchsorted(errors, cycles, "right")
            since = upto - np.concatenate([[0], upto[:-1]])
            status |= np.where(since > 0, int(Status.QEP_ERROR), 0).astype(np.uint16)
        rec["status"] = status
        return rec

    def _imu_fields(self, rec: np.ndarray, cycles: np.ndarray,
                    imu: ImuStream | None) -> np.ndarray:
        stale = np.full(len(cycles), int(Status.IMU_STALE), np.uint16)
        if imu is None or len(imu.cycle) == 0 or len(cycles) == 0:
            return stale
        first = int(np.searchsorted(imu.cycle, 0, "left"))  # packets before arm: forgotten
        idx = np.searchsorted(imu.cycle, cycles, "left") - 1
        have = idx >= first
        j = np.maximum(idx, 0)
        for name, src in (("imu_roll", imu.roll), ("imu_pitch", imu.pitch),
                          ("imu_yaw", imu.yaw), ("imu_counter", imu.counter)):
            rec[name] = np.where(have, src[j], 0)
        prev = np.concatenate([[-1], idx[:-1]])
        rec["imu_fresh"] = (have & (idx != prev)).astype(np.uint8)
        old = cycles - imu.cycle[j] > self.imu_timeout_cycles
        return np.where(~have | old, stale, 0).astype(np.uint16)

    def run_buffered(self, stream: CountStream, imu: ImuStream | None = None,
                     qep_error_cycles: np.ndarray | None = None, *,
                     ready: np.ndarray | None = None,
                     buffer_bytes: int = 1024) -> BufferedSession:
        """The session through the gateware's record buffer (``buffer_bytes``, as
        :class:`~odoscope.rtl.record_builder.RecordBuilder`) with a reader whose
        ``ready`` in cycle t is ``ready[t]`` (None: always ready): every sample, which
        were kept, and the records sent."""
        samples = self.run(stream, imu, qep_error_cycles)
        buffer = RecordBuffer(self.header.record.size, buffer_bytes)
        kept, held_full = buffer.run(samples["timestamp"].astype(np.int64), ready)
        return BufferedSession(samples, kept, held_full, _kept_records(samples, kept))


@dataclass
class BufferedSession:
    """A session through the record buffer (:meth:`GoldenModel.run_buffered`).

    ``samples``: every sample's record as :meth:`GoldenModel.run` gives it; ``kept``:
    per sample, accepted by the buffer; ``held_full``: per sample, the holding register
    was occupied in its clock (so a kept one with it set was taken as the held record
    moved on); ``records``: what the gateware sends, ``samples[kept]`` with
    ``OVERFLOW``, the carried ``QEP_ERROR`` and ``imu_fresh``."""

    samples: np.ndarray
    kept: np.ndarray
    held_full: np.ndarray
    records: np.ndarray

    @property
    def dropped(self) -> np.ndarray:
        """Sample indices of the dropped samples."""
        return np.flatnonzero(~self.kept)

    @property
    def overflow_count(self) -> int:
        return int(np.count_nonzero(~self.kept))


def _kept_records(samples: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """``samples[kept]``, each with what the dropped samples before it would have
    reported: OVERFLOW, QEP_ERROR, imu_fresh."""
    idx = np.flatnonzero(kept)
    rec = samples[idx].copy()
    if len(idx) == 0:
        return rec
    starts = np.concatenate([[0], idx[:-1] + 1])  # group of kept record j: starts[j]..idx[j]
    upto = idx[-1] + 1  # the drops after the last kept record belong to no record
    qep = (samples["status"][:upto] & int(Status.QEP_ERROR)) != 0
    carried_qep = np.logical_or.reduceat(qep, starts)
    fresh = np.logical_or.reduceat(samples["imu_fresh"][:upto] != 0, starts)
    overflow = idx > starts
    rec["status"] |= (np.where(carried_qep, int(Status.QEP_ERROR), 0)
                      | np.where(overflow, int(Status.OVERFLOW), 0)).astype(np.uint16)
    rec["imu_fresh"] = fresh.astype(np.uint8)
    return rec


class RecordBuffer:
    """The gateware's record buffer, clock by clock (rtl/record_builder.py): a holding
    register, a mover that writes a held record into a word FIFO (``buffer_bytes / 4``
    32-bit words, Amaranth's ``SyncFIFOBuffered``) one word per clock once the FIFO has
    room for all ``record_bytes / 4`` of its words, and a serialiser that sends the
    words as bytes to a reader with the given ``ready``.

    Per clock t, with the state at its start: ``move`` = a record is held, the mover is
    idle and the FIFO level is at most ``words - record_words``; a sample in t is kept
    if nothing is held or ``move``. The model keeps only counts (held, mover words left,
    FIFO level with its output register, bytes left in the serialiser), not data. Idle
    and stalled stretches (nothing held nor moving, or the reader not ready with nothing
    else to do) are skipped, so the cost is about one step per clock of traffic.
    """

    def __init__(self, record_bytes: int, buffer_bytes: int = 1024) -> None:
        if record_bytes < 4 or record_bytes % 4:
            raise ValueError(f"record_bytes must be a positive multiple of 4, not "
                             f"{record_bytes}")
        if buffer_bytes < record_bytes or buffer_bytes % 4:
            raise ValueError(f"buffer_bytes must be a multiple of 4 that holds at least one "
                             f"record ({record_bytes} bytes), not {buffer_bytes}")
        self.record_bytes = record_bytes
        self.buffer_bytes = buffer_bytes

    @property
    def capacity(self) -> int:
        """Records the buffer holds when the reader stalls: the FIFO's and the held one."""
        return self.buffer_bytes // self.record_bytes + 1

    def run(self, sample_cycles: np.ndarray,
            ready: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(kept, held_full) per sample, for samples in the strictly increasing cycles
        ``sample_cycles`` (>= 1, since arm) and the reader's ``ready`` per cycle."""
        cycles = np.asarray(sample_cycles, np.int64)
        n = len(cycles)
        kept = np.zeros(n, bool)
        held_full = np.zeros(n, bool)
        if n and (cycles[0] < 1 or np.any(np.diff(cycles) < 1)):
            raise ValueError("sample cycles must be increasing and after the arm cycle 0")
        rd = None if ready is None else np.asarray(ready, bool)
        ready_at = None if rd is None else np.flatnonzero(rd)
        words = self.buffer_bytes // 4
        rw = self.record_bytes // 4
        inner_depth = words - 1  # SyncFIFOBuffered: memory of depth - 1 + output register
        held, left, inner, r_rdy, byte_left = False, 0, 0, False, 0
        k, t = 0, 0
        while k < n:
            if not (held or left or inner or r_rdy or byte_left):
                t = max(t, int(cycles[k]))  # idle until the next sample
            rdy = rd is None or t >= len(rd) or bool(rd[t])
            move = held and left == 0 and inner + r_rdy <= words - rw
            if (not rdy and byte_left and left == 0 and not move
                    and (inner == 0 or r_rdy)):
                # stalled: nothing changes until the reader is ready or a sample comes
                j = np.searchsorted(ready_at, t)
                nxt = int(ready_at[j]) if j < len(ready_at) else max(len(rd), t + 1)
                nxt = min(nxt, int(cycles[k]))
                if nxt > t:
                    t = nxt
                    continue
            sample = cycles[k] == t
            if sample:
                held_full[k] = held
                kept[k] = not held or move
            take = byte_left == 0 or (byte_left == 1 and rdy)  # also the FIFO's r_en
            inner_read = inner != 0 and (not r_rdy or take)
            write = left != 0
            if write and inner == inner_depth and not inner_read:
                raise AssertionError("record buffer model: FIFO written while full")
            if take:
                byte_left = 4 if r_rdy else 0
            elif rdy:
                byte_left -= 1
            r_rdy = True if inner_read else (False if take else r_rdy)
            inner += int(write) - int(inner_read)
            if move:
                left, held = rw, False
            elif left:
                left -= 1
            if sample:
                held = held or kept[k]
                k += 1
            t += 1
        return kept, held_full


def run(header: SessionHeader, stream: CountStream, imu: ImuStream | None = None,
        imu_timeout_cycles: int | None = None,
        qep_error_cycles: np.ndarray | None = None) -> np.ndarray:
    """Records of one session (see :class:`GoldenModel`)."""
    return GoldenModel(header, imu_timeout_cycles).run(stream, imu, qep_error_cycles)


def run_buffered(header: SessionHeader, stream: CountStream, imu: ImuStream | None = None,
                 imu_timeout_cycles: int | None = None,
                 qep_error_cycles: np.ndarray | None = None, *,
                 ready: np.ndarray | None = None, buffer_bytes: int = 1024) -> BufferedSession:
    """One session through the record buffer (see :meth:`GoldenModel.run_buffered`)."""
    return GoldenModel(header, imu_timeout_cycles).run_buffered(
        stream, imu, qep_error_cycles, ready=ready, buffer_bytes=buffer_bytes)


def pages(header: SessionHeader, records: np.ndarray, last: bool = True) -> np.ndarray:
    """The data pages the gateware's page writer makes of ``records``."""
    return pack_data_pages(header, records, last=last)
