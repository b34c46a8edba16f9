"""Benchmark: decoding a flash image and computing curvature on the analyst's laptop.

Run by ``make bench``. Prints a markdown table for docs/BENCHMARKS.md.

- decode: a raw NAND dump (2112-byte pages with CRC-32 and BCH parity, as the gateware
  writes the flash) of 100 km at Sd = 10 mm with 8 odometers (10 million records), with
  bit flips in one page in a thousand (1 to 8 in one sector, corrected by the ECC):
  the whole reader (scan: ECC correction where the CRC fails, CRC, checks, sessions;
  then the records in page_seq order), as a ratio against reading the same file with
  numpy and summing it, measured side by side in one run (best of 3 each, file in the
  page cache for both); and the same with ``full_ecc`` (the ECC of every page decoded);
- peak memory (VmHWM) of a process that decodes the whole image chunk by chunk;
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
FLIP_EVERY = 1000  # one page in FLIP_EVERY gets bit flips


def image_path(km: float) -> Path:
    return BUILD / f"raw-{km:g}km-8odo.img"


def make_image(path: Path, km: float, n_odometers: int) -> tuple[int, int]:
    """Write a synthetic raw dump of ``km`` kilometres at 10 mm (one session: header,
    data and end pages; bit flips in one page in FLIP_EVERY); returns its record count
    and the number of bits flipped."""
    n_records = int(km * 1000 / 0.01)
    h = fmt.SessionHeader(n_odometers, 800, (80000.0,) * n_odometers,
                          tuple(360.0 * i / n_odometers for i in range(n_odometers)), 0.1365)
    rpp = fmt.records_per_page(h.record.size)
    n_pages = -(-n_records // rpp)
    rng = np.random.default_rng(0)
    flips = 0
    if path.exists() and path.stat().st_size == fmt.PAGE_SIZE * (2 + n_pages):
        return n_records, -1
    chunk = rpp * 8192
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
            for p in rng.choice(len(pages), len(pages) // FLIP_EVERY, replace=False):
                sector, k = rng.integers(0, fmt.ECC_SECTORS), int(rng.integers(1, 9))
                bits = sector * 8 * fmt.ECC_SECTOR_SIZE + rng.choice(
                    8 * fmt.ECC_SECTOR_SIZE, k, replace=False)
                np.bitwise_xor.at(pages[p], bits // 8, (1 << (bits % 8)).astype(np.uint8))
                flips += k
            f.write(pages.tobytes())
        end = image.session_end_for(h, np.zeros(0, h.record.dtype), n_pages,
                                    samples=n_records, records_written=n_records)
        f.write(image.build_end_page(end).tobytes())
    return n_records, flips


def junk_image(path: Path, n_pages: int = 200_000) -> Path:
    """One short session followed by ``n_pages`` pages, every other one erased and the
    others of an unknown magic: the bad-page bookkeeping must stay linear."""
    if path.exists() and path.stat().st_size > n_pages * fmt.PAGE_SIZE:
        return path
    h = fmt.SessionHeader(3, 800, (80000.0,) * 3, (0.0, 120.0, 240.0), 0.1365)
    recs = np.zeros(84, h.record.dtype)
    recs["sample_index"] = np.arange(84)
    image.write_image(path, h, recs)
    block = np.full((10_000, fmt.PAGE_SIZE), 0xFF, np.uint8)
    block[::2, :4] = 0
    with open(path, "ab") as f:
        for _ in range(n_pages // len(block)):
            f.write(block.tobytes())
    return path


def numpy_read_sum(path: Path) -> int:
    total = 0
    block = 64 << 20
    with open(path, "rb") as f:
        while True:
            a = np.fromfile(f, np.uint8, block)
            if not len(a):
                return total
            total += int(a.sum(dtype=np.uint64))


def decode_all(path: Path, full_ecc: bool = False) -> reader.DecodeReport:
    report = reader.DecodeReport()
    total = 0
    for _, rec in reader.iter_record_chunks(path, report=report, full_ecc=full_ecc):
        total += int(rec["long"][:, 0].sum(dtype=np.int64))
    assert report.n_bad_pages == 0 and report.records > 0 and report.corrected_bits > 0
    assert report.missing_page_seqs == 0 and report.uncorrectable_sectors == 0
    return report


def peak_rss_kib() -> int:
    """Peak resident memory of this process, KiB: VmHWM where Linux has it (ru_maxrss
    keeps the high-water mark of the parent across fork and exec, so a child started by
    a big parent would report the parent's), else ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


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
        r = decode_all(args.peak_memory_child)
        print(r.records, peak_rss_kib())
        return
    BUILD.mkdir(parents=True, exist_ok=True)
    path = image_path(args.km)
    t = time.perf_counter()
    n_records, flips = make_image(path, args.km, 8)
    gen = "cached" if flips < 0 else f"generated in {time.perf_counter() - t:.1f} s"
    size_mb = path.stat().st_size / 1e6
    numpy_read_sum(path)  # warm the page cache
    t_np, t_dec = [], []
    report = None
    for _ in range(3):
        t_np.append(best_of(numpy_read_sum, path, repeat=1))
        t = time.perf_counter()
        report = decode_all(path)
        t_dec.append(time.perf_counter() - t)
    t_np_s, t_dec_s = min(t_np), min(t_dec)
    t_full_s = best_of(decode_all, path, True, repeat=1)
    out = subprocess.run([sys.executable, __file__, "--peak-memory-child", str(path)],
                         capture_output=True, text=True, check=True).stdout.split()
    peak_mb = int(out[1]) / 1024
    rows = [
        ("image", f"raw dump, {args.km:g} km at 10 mm, 8 odometers: {n_records:,} records, "
                  f"{size_mb:,.0f} MB, bit flips in 1 page in {FLIP_EVERY} ({gen})"),
        ("numpy read + sum", f"{t_np_s:.2f} s"),
        ("decode (ECC where the CRC fails, CRC, checks, sessions)",
         f"{t_dec_s:.2f} s; {report.corrected_bits:,} bits corrected in "
         f"{report.corrected_sectors:,} sectors"),
        ("decode / numpy ratio", f"{t_dec_s / t_np_s:.2f} (goal <= 3)"),
        ("decode with the ECC of every page (full_ecc)",
         f"{t_full_s:.2f} s, ratio {t_full_s / t_np_s:.1f}"),
        ("decode peak memory (VmHWM of a child process)", f"{peak_mb:.0f} MB (goal < 1000)"),
    ]
    junk = junk_image(BUILD / "junk-422mb.img")
    numpy_read_sum(junk)
    t_np_junk = best_of(numpy_read_sum, junk)
    t_junk = best_of(reader.read_image, junk)
    rows.append((f"image of {junk.stat().st_size / 1e6:,.0f} MB, one session then pages "
                 "half erased, half of unknown magic: decode / numpy ratio",
                 f"{t_junk:.2f} s / {t_np_junk:.2f} s = {t_junk / t_np_junk:.1f}"))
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
