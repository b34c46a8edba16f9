"""bench/centreline_accuracy.py on one short random line: the rows it measures against
the analysis and the truth taken apart here, the anchors on the truth, the section."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import centreline_accuracy as ca  # noqa: E402
from accuracy import RunSpec  # noqa: E402

from odoscope.host.centreline import centreline, centreline_errors  # noqa: E402
from odoscope.host.format import Status  # noqa: E402

SPEC = RunSpec("random:5:40", laps=1, odometers=3, slip="paper", seed=5)


@pytest.fixture(scope="module")
def analysed():
    return ca.analyse(SPEC)


def test_rows_are_the_centrelines_of_each_distance(analysed):
    result, truth = analysed
    rows = ca.measure(result, truth, "r", False, anchor_every_m=15.0)
    assert [r.distance for r in rows] == ["robust", "CntS", "true", "robust + anchors"]
    rec = result.records
    valid = (rec["status"].astype(np.int64) & Status.IMU_STALE) == 0
    for row, dist in zip(rows, (result.robust.distance_m, result.distance.cnts_m,
                                result.distance.truth_m), strict=False):
        c = centreline(dist, rec["imu_yaw"], rec["imu_pitch"], valid)
        e = centreline_errors(c, truth, result.distance.time_s)
        assert row.error_3d_max_m == e.stats["3d"]["max_m"]
        assert row.horizontal_end_m == e.stats["horizontal"]["end_m"]
        assert math.isnan(row.closure_max_m)
    anchored = rows[-1]
    assert anchored.anchors == 4  # 0, 15, 30 m and the end
    assert anchored.error_3d_end_m < 1e-6  # the end is an anchor


def test_anchors_are_the_truths_positions_on_the_runs_distance(analysed):
    result, truth = analysed
    dist = result.robust.distance_m
    a = ca._anchors(result, truth, dist, 15.0)
    true = np.maximum.accumulate(result.distance.truth_m)
    for d_at, *xyz in a[1:]:
        i = int(np.searchsorted(dist, d_at))
        s = np.interp(d_at, dist[i - 1:i + 1], true[i - 1:i + 1])
        want = truth.position_m[np.searchsorted(truth.distance_m, s)]
        assert np.allclose(xyz, want, atol=2e-3)  # within a truth step (0.5 mm) + a sample
    assert np.allclose(a[0], [0.0, *truth.position_m[0]], atol=1e-6)


def test_section_has_one_line_per_configuration_and_distance(analysed):
    result, truth = analysed
    rows = ca.measure(result, truth, "random:5:40, slip paper, 3 odometers", False)
    text = ca.section(rows + rows, "cmd")
    table = [ln for ln in text.splitlines() if ln.startswith("| random")]
    assert len(table) == 3 and all("| 2 |" in ln for ln in table)
    assert "`cmd`" in text
