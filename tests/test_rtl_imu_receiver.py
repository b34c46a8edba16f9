"""ImuReceiver end to end at UART level in amaranth.sim: bytes on the pin -> samples and
counters (against host.xbus), atomic sample output, the whole configuration of a
factory-fresh MTi model (115200 -> 921600) followed by streaming, and the target baud
changed at run time (460800 -> 921600 -> 460800) with samples flowing after each
change."""

from __future__ import annotations

import itertools
import random
import struct

from amaranth.sim import Simulator

from odoscope.host import xbus
from odoscope.host.protocol import IMU_BAUDS
from odoscope.host.xbus import Mid, Xdi
from odoscope.rtl.imu_receiver import ImuReceiver, reachable_imu_bauds
from odoscope.rtl.uart_rx import divisor_for

CLOCK_HZ = 921_600 * 4  # divisors 4 (921600), 8 (460800), 16 (230400), 32 (115200)
DIVISOR = {baud: divisor_for(CLOCK_HZ, baud) for baud in IMU_BAUDS}
TARGET = DIVISOR[921_600]  # the byte-level tests run the line at 921600
FACTORY = DIVISOR[115_200]
BAUD_OF_CODE = {code: baud for baud, code in xbus.BAUD_CODES.items() if baud in IMU_BAUDS}
GAP = None
COUNTERS = ("messages", "bad_checksum", "truncated", "oversized", "unknown")


def frames(data, divisor: int, stop: int = 1) -> list[int]:
    """Pin levels, one per clock, of ``data`` sent 8N1 back to back."""
    out: list[int] = []
    for byte in data:
        for bit in [0, *((byte >> i) & 1 for i in range(8)), stop]:
            out += [bit] * divisor
    return out


def euler_message(rng, counter: int, *, extra=()) -> bytes:
    angles = struct.pack(">fff", *(rng.uniform(-180, 180) for _ in range(3)))
    items = [(Xdi.PACKET_COUNTER, counter.to_bytes(2, "big")),
             (Xdi.SAMPLE_TIME_FINE, (counter * 25).to_bytes(4, "big")),
             (Xdi.EULER_ANGLES, angles), *extra]
    return xbus.build_message(Mid.MT_DATA2, xbus.mtdata2(items))


def sample_of(raw: bytes) -> tuple[int, int, int, int] | None:
    data = xbus.parse_mtdata2(raw[4:-1])
    if not data.has_euler:
        return None
    return data.roll_bits, data.pitch_bits, data.yaw_bits, data.packet_counter


def run(levels, dut, clocks: int | None = None, device=None, baud: int = 921_600,
        changes: dict[int, int] | None = None):
    """Drive rx with ``levels`` (or let ``device`` drive it) and ``control.baud`` with
    ``baud`` (at clock t of ``changes``: ``changes[t]`` and a ``configure`` strobe, as
    the command link drives them); return the samples, the status at the end and the
    sample payload of every clock. ``run.bauds``: (clock, status.baud) at each change
    of ``status.baud``; ``run.times``: the clock of each sample."""
    samples, payloads, status = [], [], {}
    changes = changes or {}
    run.bauds, run.times = [], []

    async def tb(ctx):
        n = clocks if clocks is not None else len(levels) + 200
        ctx.set(dut.control.baud, baud)
        for t in range(n):
            if t in changes:
                ctx.set(dut.control.baud, changes[t])
            ctx.set(dut.control.configure, t in changes)
            if device is None:
                ctx.set(dut.rx, levels[t] if t < len(levels) else 1)
            else:
                ctx.set(dut.rx, device.clock(ctx.get(dut.tx)))
            await ctx.tick()
            p = dut.samples.payload
            now = (ctx.get(p.roll), ctx.get(p.pitch), ctx.get(p.yaw), ctx.get(p.counter))
            assert ctx.get(dut.status.sample) == ctx.get(dut.samples.valid)
            if ctx.get(dut.samples.valid):
                samples.append(now)
                run.times.append(t)
            payloads.append((now, ctx.get(dut.samples.valid)))
            b = ctx.get(dut.status.baud)
            if not run.bauds or run.bauds[-1][1] != b:
                run.bauds.append((t, b))
        for name in ("configured", "no_answer", "baud", "samples", *COUNTERS,
                     "framing_errors", "overruns", "last_sample_time_fine",
                     "last_status_word"):
            status[name] = ctx.get(getattr(dut.status, name))

    sim = Simulator(dut)
    sim.add_clock(1 / CLOCK_HZ)
    sim.add_testbench(tb)
    sim.run()
    return samples, status, payloads


def test_bytes_in_samples_and_counters_out():
    rng = random.Random(3)
    segments: list[tuple[bytes, str]] = []  # (bytes, "gap" | "run" | "framing")
    for i in range(30):
        kind = rng.randrange(8)
        if kind <= 2:
            segments.append((euler_message(rng, i), "run"))
        elif kind == 3:  # no Euler item: no sample
            segments.append((xbus.build_message(Mid.MT_DATA2, xbus.mtdata2(
                [(Xdi.STATUS_WORD, b"\0\0\0\x05")])), "run"))
        elif kind == 4:  # corrupt
            raw = bytearray(euler_message(rng, i))
            raw[rng.randrange(4, len(raw))] ^= 0x10
            segments.append((bytes(raw), "run"))
        elif kind == 5:  # truncated: the line goes idle
            raw = euler_message(rng, i)
            segments.append((raw[:rng.randrange(3, len(raw))], "gap"))
        elif kind == 6:
            segments.append((bytes([0x5A]), "framing"))
        else:
            segments.append((xbus.build_message(0x99, b"\x01"), "gap"))
    levels = [1] * 8 * TARGET
    tokens: list = []
    framing = 0
    for raw, kind in segments:
        if kind == "framing":
            levels += frames(raw, TARGET, stop=0) + [1] * 3 * TARGET
            framing += 1
            continue
        levels += frames(raw, TARGET) + [1] * (40 if kind == "gap" else 2) * TARGET
        tokens += list(raw) + ([GAP] if kind == "gap" else [])
    ref = xbus.XbusParser()
    expected = []
    for tok in tokens:
        if tok is GAP:
            ref.gap()
            continue
        for message in ref.feed(bytes([tok])):
            if message.mid == Mid.MT_DATA2:
                s = sample_of(message.to_bytes())
                if s:
                    expected.append(s)
    dut = ImuReceiver(CLOCK_HZ, configure_at_start=False)
    samples, status, payloads = run(levels, dut)
    assert samples == expected and len(expected) > 5
    assert {k: status[k] for k in COUNTERS} == ref.counts()
    assert status["samples"] == len(expected) < status["messages"]
    assert status["framing_errors"] == framing and status["overruns"] == 0
    assert status["truncated"] > 0 and status["bad_checksum"] > 0
    # the payload changes only in a clock with a beat
    for (before, _), (after, valid) in itertools.pairwise(payloads):
        assert after == before or valid


def test_bad_messages_never_change_the_sample():
    rng = random.Random(5)
    good = euler_message(rng, 1)
    later = euler_message(rng, 2)
    bad = [later[:-1] + bytes([later[-1] ^ 1]),  # checksum
           later[:12],  # truncated (idle gap after it)
           xbus.build_message(Mid.MT_DATA2, xbus.mtdata2([(Xdi.EULER_ANGLES, bytes(11))])),
           xbus.build_message(Mid.MT_DATA2, bytes(200)),  # oversized
           xbus.build_message(Mid.MT_DATA2, later[4:-1] + b"\x20")]  # items do not tile
    levels = frames(good, TARGET) + [1] * 40 * TARGET
    for raw in bad:
        levels += frames(raw, TARGET) + [1] * 40 * TARGET
    mark = len(levels)
    levels += frames(later, TARGET) + [1] * 40 * TARGET
    samples, status, payloads = run(levels, ImuReceiver(CLOCK_HZ, configure_at_start=False))
    assert samples == [sample_of(good), sample_of(later)]
    held = {p for p, _ in payloads[len(frames(good, TARGET)) + 10:mark]}
    assert held == {sample_of(good)}
    assert status["bad_checksum"] == 1 and status["truncated"] == 1
    assert status["oversized"] == 1 and status["unknown"] == 1
    assert status["last_sample_time_fine"] == 2 * 25


class UartMti:
    """An MTi at UART level (factory-fresh, or already configured at ``baud``): decodes
    the receiver's tx at its own divisor, answers the configuration messages, and in
    measurement state streams MTData2 every ``period`` clocks, at most ``burst`` per
    GoToMeasurement. ``sent_samples``: (sample, divisor it was sent at)."""

    def __init__(self, rng, period: int = 900, baud: int | None = None, burst: int = 6):
        self.divisor = FACTORY if baud is None else DIVISOR[baud]
        self.burst = burst
        self.rng, self.period = rng, period
        self.parser = xbus.XbusParser()
        self.out: list[int] = []
        self.pending: list[tuple[int, bytes, int | None]] = []  # (clock, bytes, divisor)
        self.t = 0
        self.rx_state = None  # (clock of the start edge) while decoding a byte
        self.rx_bits: list[int] = []
        self.mode, self.new_divisor, self.counter = "measurement", None, 0
        self.streaming = baud is not None  # configured before: streams from power-up
        self.next_sample = 500 if self.streaming else 1 << 62
        self.left = burst if self.streaming else 0
        self.sent_samples: list[tuple] = []
        self.log: list[int] = []

    def reply(self, raw: bytes, delay: int = 40, divisor: int | None = None) -> None:
        self.pending.append((self.t + delay, raw, divisor))

    def on_message(self, message: xbus.Message) -> None:
        self.log.append(message.mid)
        mid = message.mid
        if mid == Mid.GO_TO_CONFIG:
            self.mode = "config"
        elif mid == Mid.SET_OUTPUT_CONFIGURATION:
            assert message.data == xbus.output_configuration(400)
        elif mid == Mid.SET_BAUDRATE:
            self.new_divisor = DIVISOR[BAUD_OF_CODE[message.data[0]]]
        elif mid == Mid.RESET:
            self.reply(xbus.build_message(Mid.RESET_ACK))
            self.reply(xbus.build_message(Mid.WAKE_UP), delay=3000,
                       divisor=self.new_divisor or self.divisor)
            self.new_divisor = None
            self.mode = "booting"
            return
        elif mid == Mid.WAKE_UP_ACK:
            self.mode = "config"
            return
        elif mid == Mid.GO_TO_MEASUREMENT:
            self.mode = "measurement"
            self.next_sample = self.t + 500
            self.left = self.burst
        self.reply(xbus.build_message(mid + 1, message.data
                                      if mid == Mid.SET_OUTPUT_CONFIGURATION else b""))

    def clock(self, tx: int) -> int:
        t = self.t
        # decode the receiver's tx at our divisor (sample at mid-bit)
        if self.rx_state is None:
            if tx == 0:
                self.rx_state, self.rx_bits = t, []
        else:
            offset = t - self.rx_state
            if offset % self.divisor == self.divisor // 2:
                self.rx_bits.append(tx)
                if len(self.rx_bits) == 10:
                    self.rx_state = None
                    if self.rx_bits[0] == 0 and self.rx_bits[9] == 1:
                        byte = sum(b << i for i, b in enumerate(self.rx_bits[1:9]))
                        for message in self.parser.feed(bytes([byte])):
                            self.on_message(message)
        # our output
        if not self.out:
            for item in [p for p in self.pending if p[0] <= t]:
                self.pending.remove(item)
                _, raw, divisor = item
                if divisor:
                    self.divisor = divisor
                self.out = frames(raw, self.divisor) + [1] * 2 * self.divisor
                break
            else:
                if self.mode == "measurement" and self.left and t >= self.next_sample:
                    raw = euler_message(self.rng, 1000 + self.counter)
                    self.sent_samples.append((sample_of(raw), self.divisor))
                    self.counter += 1
                    self.left -= 1
                    self.next_sample = t + self.period
                    self.out = frames(raw, self.divisor) + [1] * 2 * self.divisor
        self.t += 1
        return self.out.pop(0) if self.out else 1


def test_configures_a_factory_fresh_imu_then_streams():
    mti = UartMti(random.Random(9))
    dut = ImuReceiver(CLOCK_HZ, baud=921_600, ack_timeout_us=2500, boot_timeout_us=2000,
                      retries=1)
    samples, status, _ = run(None, dut, clocks=46_000, device=mti, baud=0)
    assert mti.log == [Mid.GO_TO_CONFIG, Mid.SET_OUTPUT_CONFIGURATION, Mid.SET_BAUDRATE,
                       Mid.RESET, Mid.WAKE_UP_ACK, Mid.GO_TO_CONFIG, Mid.GO_TO_MEASUREMENT]
    assert status["configured"] == 1 and status["no_answer"] == 0
    assert status["baud"] == 921_600 and run.bauds[0] == (0, 0)
    assert mti.divisor == TARGET
    assert len(mti.sent_samples) == 6
    assert samples == [s for s, _ in mti.sent_samples]


def test_imu_baud_changed_at_run_time():
    """An MTi configured at 460800 before (streaming from power-up): the receiver finds
    it at the 460800 target; the target then becomes 921600 (control.baud and a
    configure strobe, as a WRITE_CONFIG of IMU_BAUD gives them): the IMU is found at
    the last configured baud, switched, and streams at 921600; then back to 460800.
    Every sample taken is one the MTi sent, in order, and samples flow at each baud."""
    mti = UartMti(random.Random(4), period=2800, baud=460_800, burst=3)
    dut = ImuReceiver(CLOCK_HZ, ack_timeout_us=1500, boot_timeout_us=1500, retries=1)
    first, second = 16_000, 44_000
    samples, status, _ = run(None, dut, clocks=72_000, device=mti, baud=460_800,
                             changes={first: 921_600, second: 460_800})
    configure = [Mid.GO_TO_CONFIG, Mid.SET_OUTPUT_CONFIGURATION, Mid.GO_TO_MEASUREMENT]
    switch = [Mid.GO_TO_CONFIG, Mid.SET_OUTPUT_CONFIGURATION, Mid.SET_BAUDRATE, Mid.RESET,
              Mid.WAKE_UP_ACK, Mid.GO_TO_CONFIG, Mid.GO_TO_MEASUREMENT]
    assert mti.log == configure + switch + switch
    assert status["configured"] == 1 and status["baud"] == 460_800
    assert [b for _, b in run.bauds] == [0, 460_800, 0, 921_600, 0, 460_800]
    assert run.bauds[2][0] == first + 1 and run.bauds[4][0] == second + 1
    sent = [s for s, _ in mti.sent_samples]
    assert samples == [s for s in sent if s in samples]  # a subsequence, in order
    at = {s: d for s, d in mti.sent_samples}
    for lo, hi, divisor in ((0, first, 8), (run.bauds[3][0], second, 4),
                            (run.bauds[5][0], 72_000, 8)):
        taken = [s for s, t in zip(samples, run.times, strict=True) if lo <= t < hi]
        assert len(taken) >= 3 and {at[s] for s in taken} == {divisor}


def test_silent_imu_gives_no_answer():
    dut = ImuReceiver(CLOCK_HZ, ack_timeout_us=300, retries=1)
    samples, status, _ = run([], dut, clocks=4000)
    assert samples == [] and status["no_answer"] == 1 and status["configured"] == 0


def test_parameters_refused(refused):
    refused(lambda: ImuReceiver(CLOCK_HZ, gap_bits=1), "gap_bits must be an integer in 2..255, "
            "not 1")
    refused(lambda: ImuReceiver(50_000_000, divisor_width=8),
            "the 115200 baud divisor 434 does not fit in divisor_width=8 bits")
    refused(lambda: ImuReceiver(CLOCK_HZ, baud=9600),
            "baud must be one of 115200, 230400, 460800, 921600, not 9600")
    refused(lambda: ImuReceiver(921_600 * 2, baud=921_600),
            "IMU baud 921600 has no UART divisor at 1843200 Hz (at least 4, within 2 %); "
            "reachable: 115200, 230400, 460800")
    refused(lambda: ImuReceiver(500_000, baud=115_200),
            "the factory IMU baud 115200 has no UART divisor at 500000 Hz (at least 4, "
            "within 2 %)")
    refused(lambda: ImuReceiver(921_600, baud=230_400, bauds=(115_200, 9600)),
            "bauds must be distinct bauds of 115200, 230400, 460800, 921600, "
            "not (115200, 9600)")
    refused(lambda: ImuReceiver(921_600, baud=230_400, bauds=()),
            "bauds must be distinct bauds of 115200, 230400, 460800, 921600, not ()")
    refused(lambda: ImuReceiver(921_600, baud=230_400, bauds=(115_200, 460_800, 230_400)),
            "IMU baud 460800 has no UART divisor at 921600 Hz (at least 4, within 2 %); "
            "reachable: 115200, 230400")
    refused(lambda: ImuReceiver(CLOCK_HZ, baud=230_400, bauds=(230_400, 921_600)),
            "bauds must hold the factory baud 115200 and the baud 230400, "
            "not (230400, 921600)")
    refused(lambda: ImuReceiver(CLOCK_HZ, baud=460_800, bauds=(115_200, 921_600)),
            "bauds must hold the factory baud 115200 and the baud 460800, "
            "not (115200, 921600)")


def _reference_reachable(clock_hz: int) -> tuple[int, ...]:
    """The rule of docs/imu.md, "UART", written out: a divisor round(clock / baud) of at
    least 4 whose baud is within 2 %."""
    out = []
    for baud in IMU_BAUDS:
        d = round(clock_hz / baud)
        if d >= 4 and abs(clock_hz / d - baud) <= 0.02 * baud:
            out.append(baud)
    return tuple(out)


def test_reachable_imu_bauds():
    assert reachable_imu_bauds(50_000_000) == IMU_BAUDS
    assert reachable_imu_bauds(921_600) == (115_200, 230_400)
    assert reachable_imu_bauds(921_600 * 2) == (115_200, 230_400, 460_800)
    assert reachable_imu_bauds(500_000) == ()
    rng = random.Random(11)
    clocks = [rng.randrange(400_000, 8_000_000) for _ in range(3000)]
    clocks += [b * d + e for b in IMU_BAUDS for d in (3, 4, 5, 8) for e in (-1, 0, 1)]
    for clock in clocks:
        assert reachable_imu_bauds(clock) == _reference_reachable(clock), clock
    assert ImuReceiver(50_000_000).bauds == IMU_BAUDS
    slow = ImuReceiver(921_600, baud=230_400)
    assert slow.bauds == (115_200, 230_400) and slow.divisors == {115_200: 8, 230_400: 4}
    assert ImuReceiver(CLOCK_HZ, bauds=(460_800, 115_200)).bauds == (115_200, 460_800)


def first_pulse(dut, baud: int) -> int:
    """The length in clocks of the first low pulse on ``tx`` (GoToConfig's FA: start bit
    and bit 0, two bit times) with ``control.baud`` = ``baud``: the sequence started at
    reset, or (``configure_at_start=False``) by a ``configure`` strobe."""
    sim = Simulator(dut)
    sim.add_clock(1 / dut.clock_hz)
    seen = []

    async def bench(ctx):
        ctx.set(dut.control.baud, baud)
        if not dut.configurator.start_at_reset:
            await ctx.tick().repeat(5)
            ctx.set(dut.control.configure, 1)
            await ctx.tick()
            ctx.set(dut.control.configure, 0)
        low = None
        for cycle in range(2000):
            await ctx.tick()
            # the configurator's line is never the index of a baud the build lacks
            assert IMU_BAUDS[ctx.get(dut.configurator.line)] in dut.bauds
            level = ctx.get(dut.tx)
            if low is None and not level:
                low = cycle
            elif low is not None and level:
                seen.append(cycle - low)
                return
        raise AssertionError("nothing sent to the IMU")

    sim.add_testbench(bench)
    sim.run()
    return seen[0]


def test_only_the_builds_bauds_are_selected():
    """At 921.6 kHz (bauds 115200 and 230400, divisors 8 and 4) a target of 460800 or
    921600 on ``control.baud`` selects the ``baud`` parameter, as an unknown value does;
    the build's bauds select themselves, at reset and when a configure strobe starts the
    sequence."""
    for at_start in (True, False):
        for param, divisor in ((230_400, 4), (115_200, 8)):
            for control in (0, 460_800, 921_600, 300_000):
                dut = ImuReceiver(921_600, baud=param, configure_at_start=at_start)
                assert first_pulse(dut, control) == 2 * divisor, (param, control)
        for control, divisor in ((115_200, 8), (230_400, 4)):
            dut = ImuReceiver(921_600, baud=230_400 if divisor == 8 else 115_200,
                              configure_at_start=at_start)
            assert first_pulse(dut, control) == 2 * divisor, control
