"""Benchmark: maximum sustained count rate of one quadrature channel, in simulation.

Run by ``make bench``. A steady encoder (A and B alternating, edges evenly spaced in
real time) is sampled by the decoder's clock with a random phase, as a real encoder is
asynchronous to the FPGA: edge k happens at ``t0 + k * p`` clocks and each clock edge
sees the pin levels of the edges before it. For each edge period ``p`` the
:class:`~odoscope.rtl.quadrature.QuadratureDecoder` is simulated in amaranth.sim over
``--edges`` edges forward, a pause, and as many backward, and its counts are compared
with the edges sent; a missed, extra or wrong-direction count, or an illegal-transition
flag, is a failure. The rate is quoted at 50 MHz (counts/s = 50e6 / p) to compare with
the OpenCores quad_decoder's published 1.3 MHz at 50 MHz with its 3-sample filter.

A second sweep reverses at full speed without the pause: the channel that turns back
then holds its level only ``p`` clocks, and below the filter length that pulse is a
glitch to the filter, so one forward and one backward count vanish together; the table
shows that the net count stays exact.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
from amaranth.sim import Simulator

from odoscope.rtl.quadrature import QuadratureDecoder

CLOCK_HZ = 50e6
OPENCORES_HZ = 1.3e6
STATES = [(0, 0), (1, 0), (1, 1), (0, 1)]  # forward order: A leads B


def pin_levels(period: float, n_edges: int, phase: float,
               pause: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """(levels per clock, steps): ``n_edges`` forward edges, ``pause`` clocks, then
    ``n_edges`` backward edges."""
    steps = np.concatenate([np.ones(n_edges, int), -np.ones(n_edges, int)])
    times = phase + 8 + period * np.arange(len(steps))
    times[n_edges:] += pause
    n_clocks = math.ceil(times[-1]) + 40
    # edges at or before clock c are seen at clock c
    seen = np.searchsorted(times, np.arange(n_clocks), side="right")
    state = np.concatenate([[0], np.cumsum(steps)]) % 4
    return np.array(STATES)[state[seen]], steps


def decode(levels: np.ndarray, filter_cycles: int) -> tuple[int, int, int]:
    """Simulate one decoder; returns (forward counts, backward counts, illegal flags)."""
    dut = QuadratureDecoder()
    totals = [0, 0, 0]

    async def tb(ctx):
        ctx.set(dut.filter_cycles, filter_cycles)
        for a, b in levels.tolist():
            ctx.set(dut.a, a)
            ctx.set(dut.b, b)
            await ctx.tick()
            c = ctx.get(dut.count)
            totals[0] += c == 1
            totals[1] += c == -1
            totals[2] += ctx.get(dut.error)

    sim = Simulator(dut)
    sim.add_clock(1 / CLOCK_HZ)
    sim.add_testbench(tb)
    sim.run()
    return totals[0], totals[1], totals[2]


def measure(filter_cycles: int, periods: list[float], n_edges: int, seed: int,
            pause: float = 40.0) -> list[dict]:
    rng = np.random.default_rng(seed)
    rows = []
    for p in periods:
        levels, steps = pin_levels(p, n_edges, float(rng.random()), pause)
        fwd, back, errors = decode(levels, filter_cycles)
        ok = fwd == n_edges and back == n_edges and errors == 0
        rows.append({"filter": filter_cycles, "period": p, "rate": CLOCK_HZ / p,
                     "forward": fwd, "backward": back, "errors": errors, "ok": ok,
                     "sent": len(steps)})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--edges", type=int, default=2000, help="edges each way per period")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    periods = [1.0, 1.25, 1.4, 1.5, 1.6, 1.75, 2.0, 2.5, 3.0, 4.0]
    print(f"Edge period sweep, {args.edges} edges forward + {args.edges} backward per "
          f"period, random phase (seed {args.seed}), clock {CLOCK_HZ / 1e6:.0f} MHz\n")
    print("| filter (clocks) | edge period (clocks) | rate (M counts/s) | counted fwd/back "
          "| illegal flags | no loss |")
    print("| --- | --- | --- | --- | --- | --- |")
    best = {}
    for f in (0, 3):
        rows = measure(f, periods, args.edges, args.seed)
        for r in rows:
            print(f"| {f} | {r['period']:g} | {r['rate'] / 1e6:.1f} | {r['forward']}/"
                  f"{r['backward']} of {args.edges}/{args.edges} | {r['errors']} | "
                  f"{'yes' if r['ok'] else 'NO'} |")
        # the sustained limit: the fastest period from which every slower one is clean
        clean = [r for r in rows if all(s["ok"] for s in rows if s["period"] >= r["period"])]
        best[f] = min(clean, key=lambda r: r["period"]) if clean else None
    print("\nReversal at full speed (no pause), filter 3:\n")
    print("| edge period (clocks) | counted fwd/back | lost pairs | net count error |")
    print("| --- | --- | --- | --- |")
    for r in measure(3, [1.5, 2.0, 2.5, 3.0], args.edges, args.seed, pause=0.0):
        lost = args.edges - r["forward"]
        net = r["forward"] - r["backward"]
        print(f"| {r['period']:g} | {r['forward']}/{r['backward']} | {lost} | {net} |")
    print()
    for f, r in best.items():
        if r is None:
            print(f"filter {f}: no period without loss")
            continue
        print(f"filter {f}: {r['rate'] / 1e6:.1f} M counts/s sustained at 50 MHz "
              f"(edge every {r['period']:g} clocks), {r['rate'] / OPENCORES_HZ:.0f}x the "
              f"OpenCores quad_decoder's 1.3 M counts/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
