"""Benchmark: ``odoscope analyze`` on long runs (issue 11: 100 km, 8 odometers).

Run by ``make bench``. Prints a markdown table for docs/BENCHMARKS.md: for each
configuration (default: 20 km with 3 odometers, 100 km with 8), the wall time of
``python -m odoscope.host.cli analyze IMAGE -o DIR --no-progress`` in a child process,
the samples per second and the child's peak resident memory (VmHWM, read from
``/proc/<pid>/status`` by the child itself at exit, as bench/host_decode.py does), with
the plots and ``samples.csv`` the default analyze writes.

The images are synthetic but physical (:func:`make_records`), written as raw NAND dumps
by :func:`odoscope.host.image.pack_data_pages` (CRC and BCH parity, as the gateware
writes the flash): a line of straights and elbows (radius 4 to 12 odometer radii, 15 to
90 degrees, a random direction), sampled at Sd = 10 mm as the gateware samples it (the
fastest wheel triggers), each wheel's counts from the curvature model of
docs/paper-models.md, ``d_i = s0 (1 - K r cos(theta_i - phi))``, with a random slip of
each wheel (up to about 1 %), IMU yaw and pitch turning through each elbow and roll
drifting, all with sensor noise. The golden model on a simulated 100 km pipeline would
give the same kind of records but takes hours (bench/host_decode.py: about 0.5 s per
km of records), hence the generator.

Images are cached in ``build/bench`` (regenerated when the generator's version or the
configuration changes).
"""

# Ref: docs/paper-models.md (curvature model, CntS trigger by the fastest odometer).
# Ref: docs/format.md (record layout, pages), docs/analysis.md ("At scale").

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from odoscope.host import format as fmt
from odoscope.host import image

BUILD = Path("build/bench")
VERSION = 1  # bump when the generator changes: cached images are rebuilt
SD_COUNTS = 800
COUNTS_PER_M = 80000.0
RADIUS_M = 0.1365
CLOCK_HZ = 50_000_000
SPEED_M_S = 1.0
CHUNK = 1 << 20  # records generated and packed at a time


@dataclass(frozen=True)
class Config:
    km: float
    n_odometers: int

    @property
    def name(self) -> str:
        return f"{self.km:g} km, {self.n_odometers} odometers"

    @property
    def n_records(self) -> int:
        return round(self.km * 1000.0 / (SD_COUNTS / COUNTS_PER_M))


def parse_config(text: str) -> Config:
    """``KM:N`` (e.g. ``100:8``) as a :class:`Config`; ValueError with a clear message."""
    try:
        km_text, n_text = text.split(":")
        km, n = float(km_text), int(n_text)
    except ValueError:
        raise ValueError(f"configuration must be KM:ODOMETERS (e.g. 100:8), not {text!r}"
                         ) from None
    if not km > 0:
        raise ValueError(f"km must be positive, not {km_text}")
    if not 3 <= n <= fmt.MAX_ODOMETERS:
        raise ValueError(f"odometers must be in 3..{fmt.MAX_ODOMETERS}, not {n}")
    return Config(km, n)


def header_for(n_odometers: int) -> fmt.SessionHeader:
    return fmt.SessionHeader(n_odometers, SD_COUNTS, (COUNTS_PER_M,) * n_odometers,
                             tuple(360.0 * i / n_odometers for i in range(n_odometers)),
                             RADIUS_M, clock_hz=CLOCK_HZ, pipe_outer_diameter_m=0.3239)


def _line(rng: np.random.Generator, length_m: float) -> tuple[np.ndarray, ...]:
    """Sections of the line: (start_m, curvature 1/m, direction rad) of straights and
    elbows alternating, covering ``length_m``."""
    starts, ks, dirs = [], [], []
    s = 0.0
    while s < length_m:
        straight = float(rng.uniform(5.0, 60.0))
        starts.append(s)
        ks.append(0.0)
        dirs.append(0.0)
        s += straight
        radius = float(rng.uniform(4.0, 12.0)) * RADIUS_M
        angle = np.radians(rng.uniform(15.0, 90.0))
        starts.append(s)
        ks.append(1.0 / radius)
        dirs.append(float(rng.uniform(0.0, 2.0 * np.pi)))
        s += radius * angle
    return np.array(starts), np.array(ks), np.array(dirs)


def make_records(cfg: Config, seed: int = 0):
    """Yield the records of ``cfg`` in chunks of :data:`CHUNK` (module docstring)."""
    h = header_for(cfg.n_odometers)
    n = cfg.n_odometers
    theta = np.radians(np.asarray(h.angle_deg))
    rng = np.random.default_rng(seed)
    sd_m = SD_COUNTS / COUNTS_PER_M
    starts, ks, dirs = _line(rng, cfg.km * 1000.0 * 1.05)
    s = 0.0  # centreline distance
    pos = np.zeros(n)  # each wheel's travel, metres
    t = 0.0
    yaw = pitch = roll = 0.0
    for a in range(0, cfg.n_records, CHUNK):
        count = min(CHUNK, cfg.n_records - a)
        # the section of each sample, taken at the distance of the chunk's start plus
        # nominal steps (the sample's s differs by less than a step: exact enough here)
        s_nom = s + sd_m * np.arange(count)
        sec = np.searchsorted(starts, s_nom, side="right") - 1
        k, phi = ks[sec], dirs[sec]
        ratio = 1.0 - k[:, None] * RADIUS_M * np.cos(theta[None, :] - phi[:, None])
        slip = 1.0 - np.abs(rng.normal(0.0, 0.004, (count, n)))
        step = ratio * slip
        s0 = sd_m / step.max(axis=1)  # the fastest wheel triggers after Sd
        wheel = pos + np.cumsum(step * s0[:, None], axis=0)
        pos = wheel[-1]
        turn = k * s0  # radians the axis turns in the sample
        dyaw = np.degrees(turn * np.cos(phi))
        dpitch = np.degrees(turn * np.sin(phi))
        yaw_t = yaw + np.cumsum(dyaw)
        pitch_t = np.clip(pitch + np.cumsum(dpitch), -80.0, 80.0)
        roll_t = roll + np.cumsum(rng.normal(0.0, 0.02, count))
        yaw, pitch, roll = float(yaw_t[-1]), float(pitch_t[-1]), float(roll_t[-1])
        dt = s0 / SPEED_M_S * rng.uniform(0.8, 1.25, count)
        times = t + np.cumsum(dt)
        t = float(times[-1])
        s = float(s + s0.sum())
        rec = np.zeros(count, h.record.dtype)
        idx = np.arange(a, a + count)
        rec["sample_index"] = idx
        rec["position"] = idx + 1
        rec["timestamp"] = np.round(times * CLOCK_HZ).astype(np.uint64)
        counts = np.floor(wheel * COUNTS_PER_M).astype(np.int64)
        rec["long"] = ((counts + (1 << 31)) % (1 << 32) - (1 << 31)).astype(np.int32)
        noise = rng.normal(0.0, 0.05, (count, 3))
        rec["imu_yaw"] = (yaw_t + noise[:, 0] + 180.0) % 360.0 - 180.0
        rec["imu_pitch"] = pitch_t + noise[:, 1]
        rec["imu_roll"] = (roll_t + noise[:, 2] + 180.0) % 360.0 - 180.0
        rec["imu_fresh"] = 1
        rec["imu_counter"] = idx & 0xFFFF
        yield h, rec


def image_path(cfg: Config) -> Path:
    return BUILD / f"scale-{cfg.km:g}km-{cfg.n_odometers}odo-v{VERSION}.img"


def make_image(cfg: Config, path: Path | None = None) -> tuple[Path, bool]:
    """Write (or reuse) the raw dump of ``cfg``; returns (path, generated)."""
    path = path or image_path(cfg)
    h = header_for(cfg.n_odometers)
    rpp = fmt.records_per_page(h.record.size)
    n_pages = -(-cfg.n_records // rpp)
    if path.exists() and path.stat().st_size == fmt.PAGE_SIZE * (2 + n_pages):
        return path, False
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    page_seq = 0
    carry = np.zeros(0, h.record.dtype)
    with open(tmp, "wb") as f:
        f.write(image.build_header_page(h).tobytes())
        for _, rec in make_records(cfg):
            rec = np.concatenate([carry, rec]) if len(carry) else rec
            last = int(rec["sample_index"][-1]) == cfg.n_records - 1
            full = len(rec) if last else len(rec) // rpp * rpp
            pages = image.pack_data_pages(h, rec[:full], first_page_seq=page_seq, last=last)
            carry = rec[full:]
            page_seq += len(pages)
            f.write(pages.tobytes())
        end = image.session_end_for(h, np.zeros(0, h.record.dtype), page_seq,
                                    samples=cfg.n_records, records_written=cfg.n_records)
        f.write(image.build_end_page(end).tobytes())
    tmp.replace(path)
    return path, True


def _child(argv: list[str]) -> None:
    """Run the CLI in this process, then print its peak memory (KiB) on the last line."""
    from odoscope.host import cli

    rc = cli.main(argv)
    with open("/proc/self/status") as f:
        hwm = next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
    print(f"VmHWM-KiB {hwm} rc {rc}")


@dataclass(frozen=True)
class Measure:
    config: Config
    wall_s: float
    peak_mib: float
    image_mb: float
    outputs_mb: float
    samples_file: str
    samples_mb: float


def run_analyze(path: Path, out: Path, extra: list[str] | None = None) -> tuple[float, float]:
    """``odoscope analyze`` of ``path`` into ``out`` in a child process: (wall s, peak MiB).
    Raises RuntimeError with the child's error output if it fails."""
    if out.exists():
        shutil.rmtree(out)
    argv = ["analyze", str(path), "-o", str(out), "--no-progress", *(extra or [])]
    t = time.perf_counter()
    p = subprocess.run([sys.executable, __file__, "--child", *argv], capture_output=True,
                       text=True)
    wall = time.perf_counter() - t
    last = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
    if p.returncode != 0 or not last.startswith("VmHWM-KiB") or not last.endswith("rc 0"):
        raise RuntimeError(f"analyze of {path} failed:\n{p.stderr[-4000:]}")
    return wall, int(last.split()[1]) / 1024.0


def measure(cfg: Config, workdir: Path = BUILD) -> Measure:
    path, _ = make_image(cfg, workdir / image_path(cfg).name)
    out = workdir / f"{path.stem}.analysis"
    wall, peak = run_analyze(path, out)
    sizes = sum(p.stat().st_size for p in out.iterdir())
    samples = next((p for p in sorted(out.iterdir()) if p.stem == "samples"), None)
    return Measure(cfg, wall, peak, path.stat().st_size / 1e6, sizes / 1e6,
                   samples.name if samples else "-",
                   samples.stat().st_size / 1e6 if samples else 0.0)


def samples_cost(cfg: Config, workdir: Path = BUILD) -> tuple[float, float, float, float]:
    """Seconds and MB of ``samples.csv`` and of ``samples.npz`` for the analysis of
    ``cfg`` (analysed in this process without plots, then each table written alone)."""
    from odoscope.host.analysis import analyze, write_samples_csv, write_samples_npz
    from odoscope.host.reader import read_image

    path, _ = make_image(cfg, workdir / image_path(cfg).name)
    result = analyze(read_image(path), plots=False)
    out = []
    for write, name in ((write_samples_csv, "samples.csv"), (write_samples_npz, "samples.npz")):
        target = workdir / f"{path.stem}.{name}"
        t = time.perf_counter()
        write(result, target)
        out += [time.perf_counter() - t, target.stat().st_size / 1e6]
        target.unlink()
    return out[0], out[1], out[2], out[3]


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def render(rows: list[Measure], command: str) -> str:
    lines = [f"`{command}` on {_machine()}, {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; "
             "goal: 100 km with 8 odometers under 1000 MiB peak at >= 1 M samples/s.", "",
             "| run | records | image | analyze wall time | samples/s | peak memory "
             "(VmHWM) | outputs (of which the samples table) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        n = r.config.n_records
        lines.append(f"| {r.config.name} | {n:,} | {r.image_mb:,.0f} MB | {r.wall_s:.1f} s | "
                     f"{n / r.wall_s / 1e6:.2f} M | {r.peak_mib:,.0f} MiB | "
                     f"{r.outputs_mb:,.0f} MB ({r.samples_file}: {r.samples_mb:,.0f} MB) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        _child(argv[1:])
        return 0
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", action="append", default=None, metavar="KM:N",
                   help="run length in km and odometers (repeat; default 20:3 and 100:8)")
    p.add_argument("--workdir", type=Path, default=BUILD)
    p.add_argument("--samples-cost", default=None, metavar="KM:N",
                   help="instead: time samples.csv against samples.npz for one run")
    a = p.parse_args(argv)
    try:
        configs = [parse_config(c) for c in (a.config or ["20:3", "100:8"])]
        cost = parse_config(a.samples_cost) if a.samples_cost else None
    except ValueError as e:
        print(f"analyze_scale: error: {e}", file=sys.stderr)
        return 2
    if cost is not None:
        csv_s, csv_mb, npz_s, npz_mb = samples_cost(cost, a.workdir)
        print(f"{cost.name}, {cost.n_records:,} samples: samples.csv {csv_s:.1f} s, "
              f"{csv_mb:,.0f} MB; samples.npz {npz_s:.1f} s, {npz_mb:,.0f} MB")
        return 0
    rows = []
    for cfg in configs:
        rows.append(measure(cfg, a.workdir))
        print(f"{cfg.name}: {rows[-1].wall_s:.1f} s, {rows[-1].peak_mib:.0f} MiB",
              file=sys.stderr, flush=True)
    command = "python bench/analyze_scale.py" + "".join(
        f" --config {c}" for c in (a.config or []))
    print(render(rows, command))
    return 0


if __name__ == "__main__":
    sys.exit(main())
