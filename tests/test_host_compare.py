"""host/compare.py: two bend lists of one line matched (a known stretch, missing and
extra bends), two simulated runs of one pipeline, and the ``odoscope compare`` handler."""

# Ref: docs/alignment.md ("Run-to-run comparison").

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

from odoscope.host.bends import Bend  # noqa: E402
from odoscope.host.compare import (  # noqa: E402
    CSV_COLUMNS,
    _main,
    compare,
    compare_bends,
    compare_command,
)


def bend(number, start, end, angle, direction, imu=float("nan")):
    return Bend(number=number, lap=0, start_m=start, end_m=end, length_m=end - start,
                arc_length_m=end - start, mean_curvature=0.0, angle_deg=angle,
                radius_m=1.0, direction_deg=direction, tool_direction_deg=0.0,
                peak_curvature=0.0, first=0, last=0, first_sample=0, last_sample=0,
                imu_turn_deg=imu)


def line(rng, n=25):
    starts = np.cumsum(rng.uniform(4.0, 12.0, n))
    ends = starts + rng.uniform(0.3, 1.2, n)
    return starts, ends, rng.choice([22.5, 45.0, 90.0], n), rng.uniform(0, 360, n)


def test_a_stretched_second_run_with_missing_and_extra_bends():
    rng = np.random.default_rng(4)
    s, e, ang, dirs = line(rng)
    a = [bend(i + 1, s[i], e[i], ang[i], dirs[i]) for i in range(len(s))]
    # run B: 2 % longer, 3 m offset, angles 1 deg more, directions 5 deg on; it misses
    # A's bends 3 and 10 and finds one A does not have
    def f(x):
        return 1.02 * x + 3.0

    keep = [i for i in range(len(s)) if i not in (3, 10)]
    b = [bend(k + 1, f(s[i]), f(e[i]), ang[i] + 1.0, (dirs[i] + 5.0) % 360)
         for k, i in enumerate(keep)]
    x = f(0.5 * (s[5] + s[6]))
    b.append(bend(99, x, x + 0.4, 30.0, 0.0))
    cmp = compare_bends(a, b)
    assert [(p.a, p.b) for p in cmp.pairs] == [(i, k) for k, i in enumerate(keep)]
    assert cmp.only_a == (3, 10) and cmp.only_b == (len(b) - 1,)
    for p in cmp.pairs:
        centre = 0.5 * (s[p.a] + e[p.a])
        assert p.offset_m == pytest.approx(0.02 * centre + 3.0, abs=1e-9)
        assert p.residual_m == pytest.approx(0.0, abs=1e-9)
        assert p.angle_diff_deg == pytest.approx(1.0, abs=1e-9)
        assert p.direction_diff_deg == pytest.approx(5.0, abs=1e-9)
    scales = [sp.scale for sp in cmp.alignment.spans]
    np.testing.assert_allclose(scales, 1 / 1.02, rtol=1e-9)


def test_nothing_in_common():
    a = [bend(1, 10.0, 10.5, 45.0, 0.0)]
    b = [bend(1, 10.0, 10.5, 90.0, 0.0)]  # an angle no match allows
    cmp = compare_bends(a, b)
    assert cmp.pairs == () and cmp.only_a == (0,) and cmp.only_b == (0,)
    assert cmp.alignment is None
    assert compare_bends([], b).only_b == (0,)


def test_outputs(tmp_path):
    rng = np.random.default_rng(5)
    s, e, ang, dirs = line(rng, 8)
    a = [bend(i + 1, s[i], e[i], ang[i], dirs[i]) for i in range(8)]
    b = [bend(i + 1, s[i] + 0.1, e[i] + 0.1, ang[i], float("nan")) for i in range(7)]
    cmp = compare_bends(a, b)
    rows = cmp.write_csv(tmp_path / "c.csv").read_text().splitlines()
    assert rows[0] == ",".join(CSV_COLUMNS)
    assert [r.split(",")[0] for r in rows[1:]] == ["matched"] * 7 + ["only_a"]
    assert rows[1].split(",")[-1] == ""  # direction unknown in B
    js = json.loads(cmp.write_json(tmp_path / "c.json").read_text())
    assert js["matched"] == 7 and js["only_a"] == 1 and js["direction_diff_deg"] is None
    assert js["offset_m"]["mean"] == pytest.approx(0.1)


@pytest.fixture(scope="module")
def two_runs():
    """Two runs of one random pipeline: 3 odometers seed 1 and 8 odometers seed 2, slip
    none, analysed with truth as bench/accuracy.py does."""
    from accuracy import RunSpec
    from alignment_accuracy import analyse

    return (analyse(RunSpec("random:4:60", laps=1, odometers=3, slip="none", seed=1))[0],
            analyse(RunSpec("random:4:60", laps=1, odometers=8, slip="none", seed=2))[0])


def test_two_runs_of_one_line_pair_the_same_elbows(two_runs):
    ra, rb = two_runs
    cmp = compare(ra, rb)
    assert cmp.pairs
    # every pair is one physical bend: both overlap the same true stretch of pipe
    for p in cmp.pairs:
        ba, bb = ra.bends[p.a], rb.bends[p.b]
        assert ba.true_start_m < bb.true_end_m and bb.true_start_m < ba.true_end_m
    # bends left unpaired on one side have no overlapping bend on the other
    for i in cmp.only_a:
        ba = ra.bends[i]
        assert not any(ba.true_start_m < bb.true_end_m and bb.true_start_m < ba.true_end_m
                       for bb in rb.bends)
    for j in cmp.only_b:
        bb = rb.bends[j]
        assert not any(ba.true_start_m < bb.true_end_m and bb.true_start_m < ba.true_end_m
                       for ba in ra.bends)
    # CntS: the offsets are between the bends' centres on each run's CntS records
    c = compare(ra, rb, distance="cnts")
    assert c.pairs

    def centre(result, b):
        d = result.distance.cnts_m
        return 0.5 * ((d[b.first - 1] if b.first else 0.0) + d[b.last])

    for p in c.pairs:
        ba, bb = ra.bends[p.a], rb.bends[p.b]
        assert p.a_m == centre(ra, ba) and p.b_m == centre(rb, bb)
        assert p.offset_m == pytest.approx(p.b_m - p.a_m, abs=1e-12)


def test_the_command(tmp_path, capsys):
    from odoscope.host.image import write_image
    from odoscope.sim import golden
    from odoscope.sim.pig import simulate_run

    paths = []
    for seed in (1, 2):
        run = simulate_run("random:4:60", n_odometers=3, slip="none", seed=seed)
        p = tmp_path / f"run{seed}.img"
        write_image(p, run.header, golden.run(run.header, run.counts, run.imu))
        paths.append(p)
    code, text = compare_command(paths[0], paths[1], tmp_path / "out")
    assert code == 0
    assert text.splitlines()[:2] == [f"A: {paths[0]}", f"B: {paths[1]}"]
    assert text.splitlines()[-1] == f"wrote {tmp_path / 'out'}/: compare.csv, compare.json"
    assert (tmp_path / "out" / "compare.csv").read_text().startswith("status,a_bend")
    code, text = compare_command(tmp_path / "none.img", paths[1])
    assert (code, text) == (2, f"odoscope: error: {tmp_path / 'none.img'}: no such image")
    code, text = compare_command(paths[0], paths[1], distance="cntl")
    assert (code, text) == (2, "odoscope: error: --distance must be chainage, robust or cnts, "
                               "not 'cntl'")
    # the command line: the same handler behind argparse
    assert _main([str(paths[0]), str(paths[1]), "--distance", "cnts"]) == 0
    assert "(cnts distance)" in capsys.readouterr().out
    assert _main([str(tmp_path / "none.img"), str(paths[1])]) == 2
    assert capsys.readouterr().err == f"odoscope: error: {tmp_path / 'none.img'}: no such image\n"
    junk = tmp_path / "junk.img"
    junk.write_bytes(b"\x00" * 100)
    code, text = compare_command(junk, paths[1])
    assert code == 2 and text.startswith(f"odoscope: error: {junk}") and "\n" not in text
