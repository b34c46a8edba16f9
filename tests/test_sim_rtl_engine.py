"""The RTL engine (odoscope.sim.rtl_engine): a simulated PIG run through the whole
gateware in the Verilator harness, its NAND dump decoded by the host's reader.

Every test decodes the chip the logger left (``host.reader``: scan, the session of the
header the logger reported, its records) and compares the records bit for bit with the
golden model's (sim/golden.py) for the stimulus the RTL got:

- a few seconds of the paper's test circuit on a small chip: equal records, the STATUS
  counters, the header the logger wrote against the run's, the IMU moving; the host
  client's download over the simulated command line is the chip's contents and
  ``odoscope analyze`` of it gives the analysis of the golden image (the whole chain);
- faults on the way (a factory bad block and a failed program in the session's blocks,
  damaged MTi-30 messages, encoder glitches shorter than the decoder's filter): still
  equal, and STATUS counts each fault;
- a full lap (slow) with every fault at once: slip, a factory bad block, a failed
  program, bursts of damaged IMU messages, encoder glitches;
- the engine's refusal of a run simulated at another clock.

Ref: docs/harness.md (the harness, its time base), docs/encoder_emulator.md (the step
rule and the glitches), docs/nand.md (bad blocks, program failures).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from odoscope.host import reader
from odoscope.host.format import NandGeometry, SessionHeader
from odoscope.sim import hdl
from odoscope.sim import rtl_engine as engine
from odoscope.sim.mti30 import Faults
from odoscope.sim.pig import SimRun, simulate_run
from odoscope.sim.streams import CountStream

N = 3
#: Pages of a session of a few seconds: header, data pages (37 records each), end page;
#: 4 pages per block so that a session spans blocks.
GEOMETRY = NandGeometry(2048, 64, 4, 64)


#: The engine's scaled clock (docs/system.md).
CLOCK_HZ = engine.CLOCK_HZ


def paper_run(seconds: float | None, seed: int = 1) -> SimRun:
    """One lap of the paper's test circuit at the engine's step, cut to its first
    ``seconds`` (None: the whole lap)."""
    run = simulate_run("paper-test-circuit", laps=1, n_odometers=N, seed=seed,
                       clock_hz=CLOCK_HZ, step_s=engine.STEP_S)
    if seconds is not None:
        k = round(seconds / engine.STEP_S)
        run.counts = CountStream(run.counts.counts[:k], run.counts.period_cycles)
    return run


def run_engine(run: SimRun, **options) -> engine.RtlResult:
    hdl.require("verilator")
    return engine.run_rtl(run, engine.RtlOptions(clock_hz=CLOCK_HZ, geometry=GEOMETRY,
                                                 **options))


def decode(result: engine.RtlResult, tmp_path: Path) -> tuple[SessionHeader, np.ndarray]:
    """The header and the records of the logger's session, read from the chip's dump."""
    path = tmp_path / "chip.img"
    result.chip.dump(path)
    scan = reader.scan_image(path)
    found = [s for s in scan.sessions if s.session_id == result.header.session_id]
    assert len(found) == 1, [s.summary() for s in scan.sessions]
    session = found[0]
    assert session.header is not None, session.summary()
    chunks = list(scan.iter_records(session))
    records = np.concatenate(chunks) if chunks else np.zeros(0, result.golden.dtype)
    return session.header, records


def assert_records_equal(got: np.ndarray, want: np.ndarray) -> None:
    """Bit for bit; on a mismatch the first differing pair is shown."""
    assert got.dtype == want.dtype
    if np.array_equal(got, want):
        return
    n = min(len(got), len(want))
    diff = [k for k in range(n) if got[k].tobytes() != want[k].tobytes()]
    if diff:
        k = diff[0]
        pytest.fail(f"{len(diff)} of {n} records differ (and {len(got)} vs {len(want)} "
                    f"records); first at {k}:\n  rtl    {got[k]}\n  golden {want[k]}")
    pytest.fail(f"{len(got)} records decoded, the golden model has {len(want)}")


def assert_imu_packets_are_the_valid_messages(result: engine.RtlResult) -> None:
    """The IMU packets the core took are the MTi-30's intact messages, in order, none
    skipped: a damaged message never reached a record and no good one was lost."""
    imu = result.imu
    got = list(zip(imu.counter.tolist(), imu.roll.view(np.uint32).tolist(),
                   imu.pitch.view(np.uint32).tolist(), imu.yaw.view(np.uint32).tolist(),
                   strict=True))
    sent = [(s.packet_counter, s.roll_bits, s.pitch_bits, s.yaw_bits)
            for _, s in result.imu_valid]
    assert got, "no IMU packet reached the core"
    assert got[0] in sent, f"the first packet {got[0]} is not an intact message"
    first = sent.index(got[0])
    assert got == sent[first:first + len(got)], "the packets are not the intact messages"


def assert_header_matches(got: SessionHeader, run: SimRun) -> None:
    """The logger's header carries the run's session parameters (float32 as on the
    chip); the session id is the logger's own."""
    want = run.header
    assert got.n_odometers == want.n_odometers
    assert got.sampling_distance == want.sampling_distance
    assert got.clock_hz == want.clock_hz == CLOCK_HZ
    f32 = np.float32
    assert [f32(v) for v in got.counts_per_m] == [f32(v) for v in want.counts_per_m]
    assert [f32(v) for v in got.angle_deg] == [f32(v) for v in want.angle_deg]
    assert f32(got.odometer_radius_m) == f32(want.odometer_radius_m)
    assert f32(got.pipe_outer_diameter_m) == f32(want.pipe_outer_diameter_m)
    assert got.enable_mask == (want.enable_mask if want.enable_mask is not None
                               else 2**N - 1)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """Three seconds of the paper's circuit, no faults; the host client downloads the
    flash over the simulated command line afterwards (``download`` in the result)."""
    run = paper_run(3.0)
    hdl.require("verilator")
    path = tmp_path_factory.mktemp("download") / "download.img"
    result = engine.run_rtl(run, engine.RtlOptions(clock_hz=CLOCK_HZ, geometry=GEOMETRY),
                            download=path)
    return run, result, path


def test_seconds_of_the_paper_circuit_equal_the_golden_model(clean, tmp_path):
    run, result, _ = clean
    header, records = decode(result, tmp_path)
    assert_records_equal(records, result.golden)
    assert len(records) > 50
    st = result.status
    assert st["records"] == st["samples"] == len(result.golden)
    assert st["overflows"] == st["lost_records"] == 0
    assert st["qep_errors"] == st["program_failures"] == st["bad_blocks"] == 0
    assert st["imu_bad_checksum"] == st["imu_truncated"] == 0
    assert header.session_id == result.header.session_id == st["session_id"]
    assert_header_matches(header, run)
    # the records saw the IMU move and the counters count
    for name in ("imu_roll", "imu_pitch", "imu_yaw", "imu_counter"):
        assert len(np.unique(records[name])) > 10, name
    assert np.all(np.diff(records["sample_index"].astype(np.int64)) == 1)
    assert int(np.abs(records["long"]).max()) > 100
    # the IMU packets the core took: one per step (400 Hz) from the arm to the STOP
    assert len(result.imu.cycle) >= len(run.counts.counts)
    assert np.median(np.diff(result.imu.cycle)) == pytest.approx(run.counts.period_cycles,
                                                                 abs=2)
    assert result.clocks > len(run.counts.counts) * run.counts.period_cycles


def test_the_download_over_the_link_analyses_as_the_golden_image(clean, tmp_path):
    """The whole chain: the image the host client downloaded over the simulated command
    line is the chip's first rows, and ``odoscope analyze`` of it gives the samples,
    distances, curvature and flags of an image written from the golden records."""
    import json

    from odoscope.host.cli import main
    from odoscope.host.image import write_image

    _, result, path = clean
    data = path.read_bytes()
    raw = result.chip.raw()
    rows = len(data) // GEOMETRY.raw_page_size
    assert len(data) % GEOMETRY.raw_page_size == 0 and rows >= result.status["append_row"]
    assert data == raw[:len(data)]
    write_image(tmp_path / "golden.img", result.header, result.golden)
    reports = {}
    for name, image in (("rtl", path), ("golden", tmp_path / "golden.img")):
        out = tmp_path / f"{name}-out"
        assert main(["analyze", str(image), "-o", str(out), "--no-truth",
                     "--no-progress"]) == 0
        reports[name] = (json.loads((out / "report.json").read_text()),
                         (out / "samples.csv").read_text())
    (rep, samples), (rep_gold, samples_gold) = reports["rtl"], reports["golden"]
    assert samples == samples_gold and samples.count("\n") > 50
    for key in ("header", "distance", "curvature", "flags"):
        assert rep[key] == rep_gold[key], key


def test_the_records_are_those_of_the_stimulus(clean, tmp_path):
    """The golden records come from the run's counts: a golden model fed other counts
    (one step later) differs, so the equality above is not one of two empty or
    stimulus-blind outputs."""
    from odoscope.sim import golden

    run, result, _ = clean
    _, records = decode(result, tmp_path)
    counts = run.counts.counts
    late = CountStream(np.concatenate([np.zeros((2, N), np.int32), counts[:-1]]),
                       run.counts.period_cycles)
    other = golden.run(result.header, late, result.imu,
                       imu_timeout_cycles=CLOCK_HZ // 100)
    assert not np.array_equal(records, other)


def counts_for_events(run: SimRun, targets: list[int], steps: int) -> np.ndarray:
    """Counts of ``steps`` run steps (odometer 0 only, at most one count per 4 cycles)
    whose sampling events fall exactly in the golden cycles ``targets`` (the engine puts
    one step of rest first: run step j is golden step j + 1, cycles (j + 1) P + 1 ..
    (j + 2) P; count k of n in a step lands ceil(k P / n) cycles into it,
    sim/streams.py). Each event takes the counts of its own step and the step before."""
    period = run.counts.period_cycles
    sd = run.header.sampling_distance
    most = period // 4
    counts = np.zeros((steps, N), np.int32)
    since = 0  # counts after the last event
    for t in targets:
        step = (t - 1) // period
        d = t - step * period
        for n in range(most, 0, -1):
            k = d * n // period
            if 0 < k <= n and math.ceil(k * period / n) == d and 0 <= sd - since - k <= most:
                break
        else:
            raise AssertionError(f"no counts put an event at cycle {t}")
        counts[step - 2, 0] = sd - since - k
        counts[step - 1, 0] = n
        since = n - k
    return counts


def test_records_in_the_cycles_of_imu_packets_hold_the_right_packet(tmp_path):
    """Sampling events in the cycles around the IMU beats (two cycles before to two
    after): which packet a record holds depends on the beat's cycle to the clock, so the
    engine's cycle bookkeeping of the beats is checked exactly (the long runs hit such a
    cycle only by chance)."""
    from odoscope.sim import golden

    # the IMU timing of a short run: the same seed and options give the same timing
    # whatever the counts (they are loaded after the arm)
    base = run_engine(paper_run(0.3)).imu.cycle
    run = paper_run(None)
    targets = [int(base[8 + 6 * i]) + off for i, off in enumerate([-2, -1, 0, 1, 2] * 3)]
    steps = targets[-1] // run.counts.period_cycles + 4
    run.counts = CountStream(counts_for_events(run, targets, steps), run.counts.period_cycles)
    result = run_engine(run)
    m = np.searchsorted(result.imu.cycle, targets[-1] + run.counts.period_cycles)
    assert np.array_equal(result.imu.cycle[:m], base[:m])
    _, records = decode(result, tmp_path)
    assert records["timestamp"].tolist() == targets
    assert_records_equal(records, result.golden)
    # the test can tell: the IMU beats a cycle early or late give other records
    for shift in (-1, 1):
        imu = result.imu
        moved = type(imu)(imu.cycle + shift, imu.roll, imu.pitch, imu.yaw, imu.counter)
        stream = CountStream(np.concatenate([np.zeros((1, N), np.int32), run.counts.counts]),
                             run.counts.period_cycles)
        other = golden.run(result.header, stream, moved, imu_timeout_cycles=CLOCK_HZ // 100)
        assert not np.array_equal(other, records), shift


#: Faults on the way (two seconds of the circuit: a session of rows 0..4, the header,
#: three data pages and the end page, in blocks 0 and 1), each with the STATUS counters
#: it must leave.
FAULTS = {
    # block 1 (the end page's) is a factory bad block, row 2 (the second data page)
    # fails its program: block 0 grows bad, the page is written again at row 8 (block 2)
    "nand": ({"factory_bad_blocks": [1], "program_failures": [2]},
             {"bad_blocks": 2, "program_failures": 1, "qep_errors": 0}),
    # about 5 % bad checksums, 4 % cut messages, 8 % with corrupted bytes
    "imu": ({"imu_faults": Faults(seed=7, bad_checksum_rate=0.05, truncate_rate=0.04,
                                  corrupt_rate=0.002)},
            {"bad_blocks": 0, "program_failures": 0, "qep_errors": 0}),
    # glitches of 2 cycles, shorter than the decoder's filter, one at rest (step 5), the
    # others while the odometers count
    "glitches": ({"glitches": [(0, 5), (1, 150), (2, 300), (0, 500), (2, 700)],
                  "glitch_cycles": 2},
                 {"bad_blocks": 0, "program_failures": 0, "qep_errors": 0}),
}


@pytest.mark.slow
@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_faults_lose_and_alter_no_record(fault, tmp_path):
    options, counters = FAULTS[fault]
    run = paper_run(2.0, seed=2)
    result = run_engine(run, **options)
    _, records = decode(result, tmp_path)
    assert_records_equal(records, result.golden)
    st = result.status
    assert len(records) > 50
    assert st["records"] == st["samples"] == len(result.golden)
    assert st["overflows"] == st["lost_records"] == 0
    for name, value in counters.items():
        assert st[name] == value, (name, st)
    assert result.chip.stats.program_failures == st["program_failures"]
    assert_imu_packets_are_the_valid_messages(result)
    if fault == "imu":
        assert st["imu_bad_checksum"] > 0 and st["imu_truncated"] > 0, st
        assert len(np.unique(records["imu_yaw"])) > 10  # the IMU still reached the records
    else:
        assert st["imu_bad_checksum"] == st["imu_truncated"] == 0, st
    if fault == "glitches":
        moving = [abs(int(run.counts.counts[step, i])) > 0 for i, step in options["glitches"]]
        assert moving == [False, True, True, True, True]


@pytest.mark.slow
def test_a_lap_with_every_fault_loses_and_alters_no_record(tmp_path):
    """A full lap of the paper's circuit with the slip preset ``paper``, a factory bad
    block and a failed program in the session's blocks, three bursts of damaged MTi-30
    messages and encoder glitches along the way: every record equal to the golden
    model's, and STATUS counts the faults."""
    run = paper_run(None)
    glitches = [(k % N, 200 + 800 * k) for k in range(20)]
    result = run_engine(run, factory_bad_blocks=[6], program_failures=[41],
                        imu_faults=Faults(seed=5, bad_checksum_rate=0.2, truncate_rate=0.1,
                                          corrupt_rate=0.01),
                        imu_bursts=[(5.0, 7.0), (20.0, 21.5), (38.0, 40.0)],
                        glitches=glitches, glitch_cycles=2)
    _, records = decode(result, tmp_path)
    assert_records_equal(records, result.golden)
    st = result.status
    assert len(records) > 2000 and st["records"] == st["samples"] == len(records)
    assert st["overflows"] == st["lost_records"] == st["qep_errors"] == 0
    assert st["bad_blocks"] == 2 and st["program_failures"] == 1, st
    assert st["imu_bad_checksum"] > 0 and st["imu_truncated"] > 0, st
    assert_imu_packets_are_the_valid_messages(result)
    # the bursts are bursts: outside them the IMU packets came through (one per step)
    assert len(result.imu.cycle) > 0.8 * len(run.counts.counts)
    print(f"lap with faults: {len(records)} records, {result.clocks} clocks, "
          f"{result.wall_s:.1f} s wall")


def test_a_run_at_another_clock_is_refused():
    run = simulate_run("paper-test-circuit", laps=1, n_odometers=N, seed=1,
                       clock_hz=2 * CLOCK_HZ, step_s=engine.STEP_S)
    with pytest.raises(engine.EngineError) as info:
        engine.run_rtl(run, engine.RtlOptions(clock_hz=CLOCK_HZ))
    assert str(info.value) == (f"the run was simulated at {2 * CLOCK_HZ} Hz, the logger "
                               f"runs at {CLOCK_HZ} Hz")
