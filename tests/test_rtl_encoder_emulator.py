"""EncoderEmulator in amaranth.sim: bit exact against sim.encoder.emulator_waves, and
through the real quadrature decoder against the CountStream's DDA rule."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pytest
from amaranth.hdl import Elaboratable, Module
from amaranth.sim import Simulator

from odoscope.rtl.encoder_emulator import EncoderEmulator
from odoscope.rtl.quadrature import QuadratureDecoder, latency
from odoscope.sim.encoder import GRAY, EmulatorRun, emulator_waves
from odoscope.sim.streams import CountStream


@dataclass
class Trace:
    """What a run of the emulator showed, per cycle t (read before tick t)."""

    a: np.ndarray  # (cycles, n) pin levels
    b: np.ndarray
    position: np.ndarray  # (cycles, n)
    running: np.ndarray  # (cycles,)
    takes: list[int]  # cycles with valid and ready
    underruns: int
    clipped: int
    count: np.ndarray | None = None  # decoder outputs (cycles, n), when decoders present
    error: np.ndarray | None = None


class WithDecoders(Elaboratable):
    """The emulator's a/b into one QuadratureDecoder per odometer (filter ``f``)."""

    def __init__(self, emu: EncoderEmulator, f: int) -> None:
        self.emu, self.f = emu, f
        self.decoders = [QuadratureDecoder() for _ in range(emu.n_odometers)]

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.emu = self.emu
        for i, d in enumerate(self.decoders):
            m.submodules[f"dec{i}"] = d
            m.d.comb += [d.a.eq(self.emu.a[i]), d.b.eq(self.emu.b[i]),
                         d.filter_cycles.eq(self.f)]
        return m


def simulate(emu: EncoderEmulator, n_cycles: int, offers, glitches=(), illegals=(),
             decoder_filter: int | None = None, seed: int = 0) -> Trace:
    """Drive ``offers`` [(present_cycle, steps (k, n), period)], one after the other as a
    stream producer would (valid from the present cycle until the run's steps are
    taken; junk payload and period whenever no step is being taken), ``glitches``
    [(cycle, odometer, glitch_cycles)] and ``illegals`` [(cycle, odometer)]."""
    rng = np.random.default_rng(seed)
    n = emu.n_odometers
    top = WithDecoders(emu, decoder_filter) if decoder_filter is not None else emu
    cw, pw, gw = emu.count_width, emu.period_width, emu.glitch_width
    a = np.zeros((n_cycles, n), np.uint8)
    b = np.zeros((n_cycles, n), np.uint8)
    pos = np.zeros((n_cycles, n), np.int64)
    running = np.zeros(n_cycles, np.uint8)
    count = np.zeros((n_cycles, n), np.int8)
    error = np.zeros((n_cycles, n), np.uint8)
    takes: list[int] = []
    glitch_at = {}
    for c, i, g in glitches:
        glitch_at.setdefault(c, []).append((i, g))
    illegal_at = {}
    for c, i in illegals:
        illegal_at.setdefault(c, []).append(i)
    out = {}

    async def tb(ctx):
        queue = list(offers)
        run, j = None, 0
        for t in range(n_cycles):
            if run is None and queue and queue[0][0] <= t:
                run, j = queue.pop(0), 0
            valid = run is not None
            ctx.set(emu.steps.valid, valid)
            ready = ctx.get(emu.steps.ready)
            if valid:
                for i in range(n):
                    ctx.set(emu.steps.payload[i], int(run[1][j][i]))
            else:
                for i in range(n):
                    ctx.set(emu.steps.payload[i],
                            int(rng.integers(-(1 << cw - 1), 1 << cw - 1)))
            ctx.set(emu.period, run[2] if valid and ready else
                    int(rng.integers(0, 1 << pw)))
            gs = glitch_at.get(t, [])
            ctx.set(emu.glitch, sum(1 << i for i, _ in gs))
            ctx.set(emu.glitch_cycles, gs[0][1] if gs else int(rng.integers(0, 1 << gw)))
            ctx.set(emu.illegal, sum(1 << i for i in illegal_at.get(t, [])))
            av, bv = ctx.get(emu.a), ctx.get(emu.b)
            for i in range(n):
                a[t, i] = av >> i & 1
                b[t, i] = bv >> i & 1
                pos[t, i] = ctx.get(emu.position[i])
                if decoder_filter is not None:
                    count[t, i] = ctx.get(top.decoders[i].count)
                    error[t, i] = ctx.get(top.decoders[i].error)
            running[t] = ctx.get(emu.running)
            if valid and ready:
                takes.append(t)
                j += 1
                if j == len(run[1]):
                    run = None
            await ctx.tick()
        out["underruns"] = ctx.get(emu.underruns)
        out["clipped"] = ctx.get(emu.clipped)

    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    return Trace(a, b, pos, running, takes, out["underruns"], out["clipped"],
                 count if decoder_filter is not None else None,
                 error if decoder_filter is not None else None)


def schedule(offers) -> list[EmulatorRun]:
    """The take cycles a stream producer's offers lead to: a run offered while the
    previous one runs is taken back to back at its end, else when offered."""
    runs: list[EmulatorRun] = []
    for present, steps, period in offers:
        take = max(present, runs[-1].end_cycle) if runs else present
        runs.append(EmulatorRun(take, np.asarray(steps), period))
    return runs


def random_offers(rng, n, n_runs, steps_per_run, periods, count_width, over=2):
    """Runs of random steps: zeros, +-P, P = 1, counts above P (clipped), with gaps and
    back-to-back continuations (period changes included)."""
    lo, hi = -(1 << count_width - 1), (1 << count_width - 1) - 1
    offers, t = [], int(rng.integers(0, 4))
    for _ in range(n_runs):
        p = int(rng.choice(periods))
        pe = max(p, 1)
        k = int(rng.integers(1, steps_per_run + 1))
        steps = rng.integers(-pe - over, pe + over + 1, (k, n))
        kind = rng.random((k, n))
        steps[kind < 0.15] = 0
        steps[(kind >= 0.15) & (kind < 0.3)] = pe
        steps[(kind >= 0.3) & (kind < 0.4)] = -pe
        steps = np.clip(steps, lo, hi)
        offers.append((t, steps, p))
        end = t + k * pe
        # next: back to back (offered during the last step), or after a gap
        gap = int(rng.choice([-1, 0, 1, 1, 3, 7]))
        t = end - int(rng.integers(0, pe)) if gap < 0 else end + gap
    return offers


def check_against_model(emu, offers, n_cycles, lat=5, glitches=(), illegals=(),
                        fault_model=None, seed=0):
    tr = simulate(emu, n_cycles, offers, glitches, illegals, seed=seed)
    runs = schedule(offers)
    clean = emulator_waves(runs, lat)
    waves = fault_model(clean) if fault_model else clean
    for i, w in enumerate(waves):
        lv = w.levels(n_cycles)
        bad = np.flatnonzero((lv[:, 0] != tr.a[:, i]) | (lv[:, 1] != tr.b[:, i]))
        assert not len(bad), f"odometer {i}: a/b differ from cycle {bad[:5]}"
        # position: every count emitted, shown from the pin cycle
        pin = clean[i].count_cycles - lat
        expect = np.cumsum(np.bincount(pin, clean[i].count_steps, minlength=n_cycles)
                           [:n_cycles]).astype(np.int64)
        assert tr.position[:, i].tolist() == expect.tolist()
    expected_takes = [r.take_cycle + j * r.period_cycles for r in runs
                      for j in range(len(r.steps))]
    assert tr.takes == expected_takes
    run_cycles = np.zeros(n_cycles, np.uint8)
    for r in runs:
        run_cycles[r.take_cycle + 1:r.end_cycle + 1] = 1
    assert tr.running.tolist() == run_cycles.tolist()
    ends = [r.end_cycle for r in runs]
    breaks = sum(nxt.take_cycle > r.end_cycle for r, nxt in itertools.pairwise(runs))
    assert tr.underruns == breaks + (ends[-1] < n_cycles)
    assert tr.clipped == sum(r.clipped for r in runs)
    return tr, runs, waves


@pytest.mark.parametrize("n, kw, periods, seed", [
    (1, {"count_width": 4, "period_width": 4}, [0, 1, 1, 2, 3, 5, 7, 8, 15], 1),
    (3, {}, [1, 2, 4, 6, 9, 13], 2),
    (8, {"count_width": 6, "period_width": 5}, [1, 3, 5, 8, 11, 31], 3),
])
def test_bit_exact_against_the_model(n, kw, periods, seed):
    rng = np.random.default_rng(seed)
    emu = EncoderEmulator(n, **kw)
    offers = random_offers(rng, n, 24, 12, periods, emu.count_width)
    n_cycles = schedule(offers)[-1].end_cycle + 6
    check_against_model(emu, offers, n_cycles, seed=seed)


def test_narrowest_widths_clip_every_step():
    # 2-bit counts, P = 1: every step clipped (|-2| > 1), a run of one step each time
    emu = EncoderEmulator(1, count_width=2, period_width=1)
    offers = [(3 * k, np.array([[-2]]), 1) for k in range(40)]
    tr, _, _ = check_against_model(emu, offers, 125)
    assert tr.clipped == 40 and tr.underruns == 40 and tr.position[-1, 0] == -40


def steady_offers(n_steps, counts, period, start=3):
    return [(start, np.array([[c] for c in counts] * n_steps), period)]


def test_glitches_match_the_model_and_are_ignored_while_one_runs():
    # one count every 24 cycles (pins change in cycles 28, 52, 76, ...), glitches in the
    # gaps; glitch_cycles 0 acts as 1; strobes while a glitch runs are ignored
    emu = EncoderEmulator(1)
    offers = steady_offers(12, [1], 24)
    glitches = [(30, 0, 3), (58, 0, 0), (80, 0, 5), (81, 0, 2), (85, 0, 7), (88, 0, 1),
                (126, 0, 15)]

    def faults(waves):
        w = waves[0]
        for s, g in ((30, 3), (58, 1), (80, 5), (88, 1), (126, 15)):
            w = w.with_glitch(s + 1, g, "a")
        return [w]

    check_against_model(emu, offers, 12 * 24 + 10, glitches=glitches, fault_model=faults)
    # a strobe in the glitch's last cycle is ignored, one in the cycle after it is taken
    tr = simulate(emu, 20, [], [(10, 0, 2), (12, 0, 1), (13, 0, 2)])
    assert np.flatnonzero(tr.a[:, 0]).tolist() == [11, 12, 14, 15]
    assert not tr.b.any() and not tr.position.any()


def quiet(w, width, after):
    """A pin cycle from which a glitch of ``width`` cycles lies clear of ``w``'s pin
    transitions, after cycle ``after``."""
    edges = w.cycle[w.cycle > after]
    gaps = np.flatnonzero(np.diff(edges) >= width + 7)
    return int(edges[gaps[0]]) + 3


def merged_pairs(w, lat, n_faults, spacing):
    """Strobe cycles and count indexes for illegal transitions: count k merged with
    k + 1 (same direction), the strobe in the decision cycle of count k - 1."""
    out = []
    k = 2
    while len(out) < n_faults and k + 1 < len(w.count_steps):
        if w.count_steps[k] == w.count_steps[k + 1]:
            out.append((int(w.count_cycles[k - 1]) - lat - 1, k))
            k += spacing
        else:
            k += 1
    return out


def test_illegal_transitions_match_the_model():
    rng = np.random.default_rng(7)
    emu = EncoderEmulator(2)
    steps = rng.integers(-4, 5, (30, 2))
    offers = [(2, steps, 9)]
    lat = 5
    clean = emulator_waves(schedule(offers), lat)
    pairs = [merged_pairs(w, lat, 4, 5) for w in clean]
    illegals = [(s, i) for i, p in enumerate(pairs) for s, _ in p]

    def faults(waves):
        out = []
        for w, p in zip(waves, pairs, strict=True):
            for _, k in reversed(p):  # later ones first: earlier indexes stay valid
                w = w.with_illegal(k)
            out.append(w)
        return out

    check_against_model(emu, offers, 2 + 30 * 9 + 4, illegals=illegals, fault_model=faults)


@pytest.mark.parametrize("f, seed", [(1, 11), (3, 12)])
def test_through_the_decoder_counts_follow_the_dda_rule(f, seed):
    # the shift documented in docs/encoder_emulator.md: CountStream cycle + c0 + 1 + latency
    rng = np.random.default_rng(seed)
    n, period, n_steps, c0 = 3, int(rng.integers(6, 13)), 200, 5
    if f == 1:  # any rate up to one count per cycle
        steps = rng.integers(-period, period + 1, (n_steps, n))
    else:  # pulses at least f clocks long: |n| <= P / f
        steps = rng.integers(-(period // f), period // f + 1, (n_steps, n))
    n_cycles = c0 + n_steps * period + latency(f) + 4
    tr = simulate(EncoderEmulator(n), n_cycles, [(c0, steps, period)], decoder_filter=f)
    stream = CountStream(steps, period)
    for i in range(n):
        cyc, st = stream.edges(i)
        got = np.flatnonzero(tr.count[:, i])
        assert got.tolist() == (cyc + c0 + 1 + latency(f)).tolist()
        assert tr.count[got, i].tolist() == st.tolist()
        assert not tr.error[:, i].any()
    assert tr.takes == [c0 + j * period for j in range(n_steps)]


def test_through_the_decoder_faults():
    f, lat = 3, latency(3)
    emu = EncoderEmulator(1)
    offers = steady_offers(16, [2, 1, 3], 30)
    n_cycles = 3 + 48 * 30 + 12
    clean = emulator_waves(schedule(offers), lat)[0]
    pairs = merged_pairs(clean, lat, 3, 8)
    w = clean
    for _, k in reversed(pairs):
        w = w.with_illegal(k)
    # glitches in quiet gaps: shorter than the filter (1, 2) and as long (3) or longer (6)
    glitches = []
    for g, after in ((1, 100), (2, 400), (3, 700), (6, 1000)):
        at = quiet(w, g, after)
        glitches.append((at - 1, 0, g))
        w = w.with_glitch(at, g, "a")
    tr = simulate(emu, n_cycles, offers, glitches, [(s, 0) for s, _ in pairs],
                  decoder_filter=f)
    lv = w.levels(n_cycles)
    assert lv[:, 0].tolist() == tr.a[:, 0].tolist() and lv[:, 1].tolist() == tr.b[:, 0].tolist()
    assert np.flatnonzero(tr.error[:, 0]).tolist() == w.error_cycles.tolist()
    assert len(w.error_cycles) == 3
    # counts: the merged pairs vanish; the short glitches count nothing; the long ones
    # count once and back, their first edge's count direction set by the Gray state
    got = np.flatnonzero(tr.count[:, 0])
    extra = sorted(set(got.tolist()) - set(w.count_cycles.tolist()))
    assert set(w.count_cycles.tolist()) <= set(got.tolist())
    expect = []
    for s, _, g in glitches[2:]:
        state = int(tr.a[s, 0]), int(tr.b[s, 0])  # in the strobe cycle: not inverted yet
        first = 1 if GRAY.index(state) in (0, 2) else -1
        expect += [(s + 1 + lat, first), (s + 1 + g + lat, -first)]
    assert [(c, int(tr.count[c, 0])) for c in extra] == expect


def test_illegal_then_reverse_jumps_back_and_strobes_while_merged_are_ignored():
    # the merged count's follower goes the other way: a second illegal transition, and
    # the pins end on the Gray state of the position again
    emu = EncoderEmulator(1)
    offers = [(2, np.array([[1], [1], [-1], [0], [0]]), 10)]
    lat = latency(1)
    tr = simulate(emu, 2 + 50 + 8, offers, illegals=[(5, 0)], decoder_filter=1)
    # counts decided in cycles 12 (+1) and 22 (+1, merged into 12) and 32 (-1)
    assert np.flatnonzero(tr.error[:, 0]).tolist() == [13 + lat]
    tr = simulate(emu, 2 + 50 + 8, [(2, np.array([[1], [-1], [0]]), 10)],
                  illegals=[(5, 0)], decoder_filter=1)
    assert np.flatnonzero(tr.error[:, 0]).tolist() == [13 + lat, 23 + lat]
    assert not tr.count[:, 0].any()
    assert tr.position[-1, 0] == 0 and (tr.a[-1, 0], tr.b[-1, 0]) == GRAY[0]
    # a strobe between the merged counts (cycle 15) is ignored: counts 32 and 42 are normal
    tr = simulate(emu, 2 + 50 + 8, [(2, np.array([[1], [1], [1], [1]]), 10)],
                  illegals=[(5, 0), (15, 0)], decoder_filter=1)
    assert np.flatnonzero(tr.error[:, 0]).tolist() == [13 + lat]
    assert np.flatnonzero(tr.count[:, 0]).tolist() == [33 + lat, 43 + lat]


def test_parameters_are_checked(refused):
    for name, lo, hi in (("n_odometers", 1, 16), ("count_width", 2, 16),
                         ("period_width", 1, 32), ("glitch_width", 1, 8)):
        for bad in (lo - 1, hi + 1, 8.0, "8", None, True):
            kw = {"n_odometers": bad} if name == "n_odometers" else {name: bad}
            n = kw.pop("n_odometers", 3)
            refused(lambda n=n, kw=kw: EncoderEmulator(n, **kw),
                    f"{name} must be an integer in {lo}..{hi}, not {bad!r}")


class TakeWhenIdle(Elaboratable):
    """Offers a step of -2 counts with period 1 whenever the emulator is idle."""

    def __init__(self) -> None:
        self.emu = EncoderEmulator(1, count_width=2, period_width=1)

    def elaborate(self, platform) -> Module:
        m = Module()
        m.submodules.emu = emu = self.emu
        m.d.comb += [emu.steps.valid.eq(~emu.running), emu.steps.payload[0].eq(-2),
                     emu.period.eq(1)]
        return m


@pytest.mark.slow
def test_underruns_and_clipped_saturate():
    # P = 1 and |-2| > 1: every step is clipped, each one-step run ends in an underrun;
    # a step is taken at ticks 0, 2, 4, ..., an underrun counted at ticks 1, 3, 5, ...
    top = TakeWhenIdle()
    emu = top.emu
    seen = []

    async def tb(ctx):
        for ticks in (2 * 65534, 10):
            await ctx.tick().repeat(ticks)
            seen.append((ctx.get(emu.underruns), ctx.get(emu.clipped),
                         ctx.get(emu.position[0])))

    sim = Simulator(top)
    sim.add_clock(1e-6)
    sim.add_testbench(tb)
    sim.run()
    assert seen == [(65534, 65534, -65534), (65535, 65535, -65539)]
