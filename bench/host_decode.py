"""Benchmark: decoding a flash image and computing curvature on the analyst's laptop.

Run by ``make bench``. Prints a markdown table for docs/BENCHMARKS.md.

- decode: read + CRC check + record extraction of a synthetic image of 100 km at
  Sd = 10 mm with 8 odometers (10 million records), as a ratio against reading the same
  file with numpy and summing it, measured side by side in one run (best of 3 each,
  file in the page cache for both);
- peak memory (ru_maxrss) of a process that decodes the whole image chunk by chunk;
- curvature throughput, samples per second, for 3 and 8 odometers;
- the golden model on 10 laps of the paper's test circuit (simulated counts in).
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from odoscope.host import format as fmt
from odoscope.host import image, reader
from odoscope.host.curvature import curvature

BUILD = Path("build/bench")


def make_image(path: Path, km: float, n_odometers: int) -> int:
    """Write a synthetic image of ``km`` kilometres at 10 mm; returns its record count."""
    n_records = int(km * 1000 / 0.01)
    h = fmt.SessionHeader(n_odometers, 800, (80000.0,) * n_odometers,
                          tuple(360.0 * i / n_odometers for i in range(n_odometers)), 0.1365)
    if path.exists() and path.stat().st_size == fmt.PAGE_SIZE * (
            1 + -(-n_records // fmt.records_per_page(h.record.size))):
        return n_records
    rpp = fmt.records_per_page(h.record.size)
    chunk = rpp * 8192
    rng = np.random.default_rng(0)
    with open(path, "wb") as f:
        f.write(image.build_header_page(h).tobytes())
        for start in range(0, n_records, chunk):
            count = min(chunk, n_records - start)
            rec = np.zeros(count, h.record.dtype)
            idx = np.arange(start, start + count)
            rec["sample_index"] = idx
            rec["position"] = idx + 1
            rec["timestamp"] = idx * 1_000_000
            rec["long"] = (idx[:, None] + 1) * 800 - rng.integers(0, 50, (count, n_odometers))
            pages = image.pack_data_pages(h, rec, first_page_seq=start // rpp,
                                          last=start + count == n_records)
            f.write(pages.tobytes())
    return n_records


def numpy_read_sum(path: Path) -> int:
    total = 0
    block = 64 << 20
    with open(path, "rb") as f:
        while True:
            a = np.fromfile(f, np.uint8, block)
            if not len(a):
                return total
            total += int(a.sum(dtype=np.uint64))


def decode_all(path: Path) -> int:
    report = reader.DecodeReport()
    total = 0
    for _, rec in reader.iter_record_chunks(path, report=report):
        total += int(rec["long"][:, 0].sum(dtype=np.int64))
    assert report.n_bad_pages == 0 and report.records > 0
    return report.records


def best_of(fn, *args, repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return min(times)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--km", type=float, default=100.0)
    p.add_argument("--peak-memory-child", type=Path, default=None)
    args = p.parse_args()
    if args.peak_memory_child:
        n = decode_all(args.peak_memory_child)
        print(n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
        return
    BUILD.mkdir(parents=True, exist_ok=True)
    path = BUILD / f"synthetic-{args.km:g}km-8odo.img"
    t = time.perf_counter()
    cached = path.exists()
    n_records = make_image(path, args.km, 8)
    gen = "cached" if cached else f"generated in {time.perf_counter() - t:.1f} s"
    size_mb = path.stat().st_size / 1e6
    numpy_read_sum(path)  # warm the page cache
    t_np, t_dec = [], []
    for _ in range(3):
        t_np.append(best_of(numpy_read_sum, path, repeat=1))
        t_dec.append(best_of(decode_all, path, repeat=1))
    t_np_s, t_dec_s = min(t_np), min(t_dec)
    out = subprocess.run([sys.executable, __file__, "--peak-memory-child", str(path)],
                         capture_output=True, text=True, check=True).stdout.split()
    peak_mb = int(out[1]) / 1024
    rows = [
        ("image", f"{args.km:g} km at 10 mm, 8 odometers: {n_records:,} records, "
                  f"{size_mb:,.0f} MB ({gen})"),
        ("numpy read + sum", f"{t_np_s:.2f} s"),
        ("decode + CRC check", f"{t_dec_s:.2f} s"),
        ("decode / numpy ratio", f"{t_dec_s / t_np_s:.2f} (goal <= 3)"),
        ("decode peak memory (ru_maxrss)", f"{peak_mb:.0f} MB (goal < 1000)"),
    ]
    rng = np.random.default_rng(1)
    for n in (3, 8):
        d = 0.01 + rng.normal(0, 1e-4, (10_000_000, n))
        best = best_of(curvature, d, 0.1365)
        rows.append((f"curvature N={n}, 10 M samples", f"{10e6 / best / 1e6:.1f} M samples/s "
                     "(goal >= 20)"))
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run
    from odoscope.sim.pipeline import load_pipeline

    run = simulate_run(load_pipeline("paper-test-circuit"), laps=10, seed=1)
    best = best_of(golden.run, run.header, run.counts, run.imu)
    rows.append(("golden model, 10 laps of the test circuit", f"{best:.2f} s for "
                 f"{len(golden.run(run.header, run.counts, run.imu)):,} records (goal < 2 s)"))
    print("| measure | result |")
    print("| --- | --- |")
    for k, v in rows:
        print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
