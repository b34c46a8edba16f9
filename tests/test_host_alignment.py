"""host/alignment.py: the reference CSV parser, the matcher, and the map recovered exactly
from a known stretch; one short simulated run against its truth."""

# Ref: docs/alignment.md (reference CSV format, matching, the map).

from __future__ import annotations

import csv
import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

BENCH = Path(__file__).resolve().parent.parent / "bench"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

from odoscope.host.alignment import (  # noqa: E402
    COLUMNS,
    AlignParams,
    Reference,
    ReferenceFileError,
    RunEntry,
    align,
    align_analysis,
    analysis_distance,
    bend_entries,
    match_sequences,
    parse_references,
    read_references,
    references_csv,
)

# ------------------------------------------------------------------ a known stretch

#: Knots of the true chainage against the run's distance: (run m, chainage m). The
#: run is 2.5 % short, then 2.4 % short, then exact, then 4 % short; the launch is at
#: chainage 500 m.
KNOTS = np.array([[0.0, 500.0], [40.0, 541.0], [95.0, 597.3], [130.0, 632.3],
                  [200.0, 705.22]])


def stretch(run_m):
    """The true chainage of run distances (piecewise linear through KNOTS, the end
    spans' scales beyond)."""
    x, y = KNOTS[:, 0], KNOTS[:, 1]
    run_m = np.asarray(run_m, dtype=np.float64)
    out = np.interp(run_m, x, y)
    s0 = (y[1] - y[0]) / (x[1] - x[0])
    s1 = (y[-1] - y[-2]) / (x[-1] - x[-2])
    out = np.where(run_m < x[0], y[0] + (run_m - x[0]) * s0, out)
    return np.where(run_m > x[-1], y[-1] + (run_m - x[-1]) * s1, out)


def run_arrays(n=20001):
    """A run of n records 1 cm apart, one record every 20 ms."""
    d = np.arange(n) * 0.01
    t = np.arange(n) * 0.02
    return t, d, np.arange(n, dtype=np.int64) * 3 + 7


def test_markers_at_the_knots_recover_the_stretch_exactly():
    t, d, _ = run_arrays()
    k = (KNOTS[:, 0] / 0.01).round().astype(int)
    refs = [Reference("marker", float(stretch(d[i])[()]), time_s=float(t[i])) for i in k]
    al = align(refs, time_s=t, distance_m=d, params=AlignParams(min_extrapolation_m=0))
    assert al.status == ("anchor",) * len(refs)
    np.testing.assert_allclose(al.apply(d), stretch(d), rtol=0, atol=1e-9)
    np.testing.assert_allclose(al.after_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(al.before_m, d[k] - KNOTS[:, 1], atol=1e-9)
    np.testing.assert_allclose([s.scale for s in al.spans],
                               np.diff(KNOTS[:, 1]) / np.diff(KNOTS[:, 0]), rtol=1e-12)
    assert al.flagged_spans == [3]  # 4 % short: beyond the 3 % flag
    # leave-one-out: the straight line through the neighbours at each inner knot
    x, y = KNOTS[:, 0], KNOTS[:, 1]
    inner = y[:-2] + (x[1:-1] - x[:-2]) * (y[2:] - y[:-2]) / (x[2:] - x[:-2]) - y[1:-1]
    np.testing.assert_allclose(al.loo_m[1:-1], inner, rtol=1e-9)
    # the first knot: the second span's scale carried back (min_extrapolation_m 0)
    first = y[1] - x[1] * (y[2] - y[1]) / (x[2] - x[1]) - y[0]
    assert al.loo_m[0] == pytest.approx(first, rel=1e-9)


def test_time_between_records_is_interpolated_and_samples_name_records():
    t, d, sidx = run_arrays()
    refs = [Reference("marker", 600.0, time_s=1.0 + 0.005),  # between two records
            Reference("weld", 700.0, sample=int(sidx[15000])),
            Reference("weld", 710.0, sample=int(sidx[15000]) + 1),  # no such record
            Reference("marker", 800.0, time_s=float(t[-1]) + 1.0)]  # after the run
    al = align(refs, time_s=t, distance_m=d, sample_index=sidx)
    assert al.status == ("anchor", "anchor", "not_in_run", "outside")
    assert al.run_m[0] == pytest.approx(0.5025, abs=1e-12)
    assert al.run_m[1] == pytest.approx(150.0, abs=1e-12)
    assert [a.via for a in al.anchors] == ["time", "sample"]


def test_one_anchor_is_an_offset_and_the_ends_use_a_long_enough_span():
    t, d, _ = run_arrays()
    one = align([Reference("marker", 1234.5, time_s=float(t[1000]))], time_s=t, distance_m=d)
    np.testing.assert_allclose(one.apply([0.0, 10.0, 50.0]), [1224.5, 1234.5, 1274.5])
    assert one.to_dict()["extrapolation"] == "offset only (one anchor)"
    # anchors at run 10, 10.5 (a short span, 5 % long) and 60 m
    refs = [Reference("marker", 10.0, time_s=float(t[1000])),
            Reference("marker", 10.525, time_s=float(t[1050])),
            Reference("marker", 60.0, time_s=float(t[6000]))]
    short = align(refs, time_s=t, distance_m=d, params=AlignParams(min_extrapolation_m=0))
    long = align(refs, time_s=t, distance_m=d, params=AlignParams(min_extrapolation_m=10))
    # before the first anchor: the short span's 1.05, or the 10 m+ span's scale
    assert short.apply(0.0)[()] == pytest.approx(10.0 - 10.0 * 1.05, abs=1e-9)
    assert long.apply(0.0)[()] == pytest.approx(10.0 - 10.0 * 50.0 / 50.0, abs=1e-9)
    # after the last anchor both use the last span (49.5 m long)
    s = (60.0 - 10.525) / 49.5
    for al in (short, long):
        assert al.apply(70.0)[()] == pytest.approx(60.0 + 10.0 * s, abs=1e-9)


def bend_course(rng, n=40):
    """True bend positions (chainage of start and end), angles and directions."""
    starts = np.cumsum(rng.uniform(3.0, 9.0, n)) + 500.0
    ends = starts + rng.uniform(0.2, 1.5, n)
    angles = rng.choice([11.25, 22.5, 45.0, 60.0, 90.0], n)
    dirs = rng.uniform(0, 360, n)
    return starts, ends, angles, dirs


def inverse_stretch(c):
    return np.interp(c, KNOTS[:, 1], KNOTS[:, 0])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_bends_matched_with_missing_and_extra_entries_recover_the_stretch(seed):
    rng = np.random.default_rng(seed)
    a, b, ang, dirs = bend_course(rng, 30)
    # no bend straddles a knot of the stretch (its centre would not map exactly)
    inside = (a > KNOTS[0, 1] + 1) & (b < KNOTS[-1, 1] - 1)
    inside &= ~np.any((a[:, None] < KNOTS[None, :, 1]) & (b[:, None] > KNOTS[None, :, 1]),
                      axis=1)
    a, b, ang, dirs = a[inside], b[inside], ang[inside], dirs[inside]
    # the knots of the stretch are at bend centres, so the map can be exact
    n = len(a)
    refs = [Reference("bend", float(a[i]), end_chainage_m=float(b[i]),
                      angle_deg=float(ang[i]), direction_deg=float(dirs[i]))
            for i in range(n)]
    run_a, run_b = inverse_stretch(a), inverse_stretch(b)
    entries = [RunEntry("bend", float(run_a[i]), float(run_b[i]), float(ang[i]),
                        float(dirs[i]), index=i) for i in range(n)]
    missing_in_run = set(rng.choice(n, 3, replace=False).tolist())
    missing_in_refs = set(rng.choice(sorted(set(range(n)) - missing_in_run), 3,
                                     replace=False).tolist())
    run_entries = [e for i, e in enumerate(entries) if i not in missing_in_run]
    # extra run bends (false alarms, bends the drawing lacks): far from every bend
    for x in (rng.uniform(0, 200, 40)):
        gap = np.min(np.abs(np.concatenate([run_a, run_b]) - x))
        if gap > 2.5 and len(run_entries) < n + 3:
            run_entries.append(RunEntry("bend", float(x), float(x) + 0.3, 45.0, 0.0))
    ref_list = [r for i, r in enumerate(refs) if i not in missing_in_refs]
    order = rng.permutation(len(run_entries))
    run_entries = [run_entries[k] for k in order]
    al = align(ref_list, entries=run_entries)
    expect = {}
    for k, e in enumerate(run_entries):
        if e.index >= 0 and e.index not in missing_in_refs:
            expect[[r is refs[e.index] for r in ref_list].index(True)] = k
    assert dict(al.matched) == expect
    assert set(al.unmatched_references) == {k for k, r in enumerate(ref_list)
                                            if refs.index(r) in missing_in_run}
    assert len(al.unmatched_entries) == len(run_entries) - len(expect)
    # anchors at matched bend centres, chainage exact: the map is the stretch between
    # the first and last anchor
    lo, hi = al.anchor_run_m[0], al.anchor_run_m[-1]
    x = np.linspace(lo, hi, 5001)
    knot_inside = KNOTS[(KNOTS[:, 0] > lo) & (KNOTS[:, 0] < hi), 0]
    err = al.apply(x) - stretch(x)
    # exact except in the spans that hold a knot of the stretch
    spans = np.searchsorted(al.anchor_run_m, x)
    bent = set(np.searchsorted(al.anchor_run_m, knot_inside).tolist())
    plain = ~np.isin(spans, list(bent))
    np.testing.assert_allclose(err[plain], 0.0, atol=1e-9)


def test_the_coarse_fit_finds_a_run_several_percent_short():
    rng = np.random.default_rng(7)
    a, _, ang, _ = bend_course(rng, 60)
    refs = [Reference("bend", float(x), angle_deg=float(g)) for x, g in zip(a, ang,
                                                                            strict=True)]
    run = (a - 500.0) * 0.93 + 12.0  # 7 % short, launched 12 m into the run's distance
    entries = [RunEntry("bend", float(x), float(x), float(g)) for x, g in zip(run, ang,
                                                                            strict=True)]
    al = align(refs, entries=entries)
    assert sorted(al.matched) == [(i, i) for i in range(len(a))]
    np.testing.assert_allclose(al.apply(run), a, atol=1e-9)
    # without the search (scale 1 only) the far pairs drift out of the coarse gate
    fixed = align(refs, entries=entries, params=AlignParams(max_scale_error=0))
    assert len(fixed.matched) < len(a)


def test_angles_keep_a_missed_bend_from_taking_its_neighbour():
    # reference 1 (90 deg) was missed by the run; a 65 deg run bend 0.3 m away is a
    # different bend: the angle gate (20 deg) keeps them apart
    refs = [Reference("bend", c, angle_deg=g) for c, g in
            ((10.0, 45.0), (20.0, 90.0), (30.0, 45.0), (40.0, 45.0))]
    entries = [RunEntry("bend", x, x, g) for x, g in
               ((10.0, 45.0), (20.3, 65.0), (30.0, 45.0), (40.0, 45.0))]
    al = align(refs, entries=entries)
    assert al.matched == [(0, 0), (2, 2), (3, 3)]
    assert al.unmatched_entries == (1,)
    loose = align(refs, entries=entries, params=AlignParams(angle_tolerance_deg=90))
    assert (1, 1) in loose.matched


def test_match_sequences_is_monotone_and_one_to_one():
    # two entries near one reference: only the nearer pairs
    pairs = match_sequences(np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.9, 1.05, 2.0]),
                            tolerance_m=0.3)
    assert pairs == [(0, 0), (1, 2), (2, 3)]
    # a crossing is never chosen: 1.0 ~ 1.1 and 1.2 ~ 0.95 cannot both pair
    pairs = match_sequences(np.array([1.0, 1.2]), np.array([0.95, 1.1]), tolerance_m=0.3)
    assert len(pairs) == 2 and pairs == [(0, 0), (1, 1)]
    assert match_sequences(np.zeros(0), np.array([1.0]), tolerance_m=1) == []
    # kinds never cross
    assert match_sequences(np.array([1.0]), np.array([1.0]), tolerance_m=1,
                           ref_kind=["weld"], entry_kind=["bend"]) == []


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_match_sequences_finds_the_true_pairs(data):
    n = data.draw(st.integers(1, 40))
    gaps = data.draw(st.lists(st.floats(1.5, 20.0), min_size=n, max_size=n))
    ref = np.cumsum(gaps)
    noise = np.array(data.draw(st.lists(st.floats(-0.2, 0.2), min_size=n, max_size=n)))
    present = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    keep_ref = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    entries = (ref + noise)[present]
    truth_pairs = []
    ri = np.flatnonzero(keep_ref)
    ej = {int(i): k for k, i in enumerate(np.flatnonzero(present))}
    for a, i in enumerate(ri):
        if int(i) in ej:
            truth_pairs.append((a, ej[int(i)]))
    got = match_sequences(ref[keep_ref], entries, tolerance_m=0.5)
    assert got == truth_pairs


def test_a_wrong_marker_time_is_an_outlier_and_leaves_the_map_alone():
    t, d, _ = run_arrays()
    k = [1000, 5000, 9000, 13000, 17000]
    good = [Reference("marker", float(stretch(d[i])[()]), time_s=float(t[i])) for i in k]
    bad = Reference("marker", float(stretch(d[11000])[()]), time_s=float(t[11000] + 4.0))
    al = align([*good, bad], time_s=t, distance_m=d)
    assert al.status[-1] == "outlier"
    ref = align(good, time_s=t, distance_m=d)
    np.testing.assert_array_equal(al.apply(d), ref.apply(d))
    # a marker out of order with the others is inconsistent
    swapped = Reference("marker", float(stretch(d[3000])[()]), time_s=float(t[15000]))
    al = align([*good, swapped], time_s=t, distance_m=d)
    assert al.status[-1] == "inconsistent"
    assert len(al.anchors) == len(good)


def test_a_match_out_of_order_with_the_markers_is_inconsistent():
    t, d, _ = run_arrays()
    refs = [Reference("marker", 100.0, time_s=float(t[10000])),
            Reference("marker", 110.0, time_s=float(t[11000])),
            Reference("bend", 100.3, angle_deg=45.0),  # after marker 1 ...
            Reference("bend", 105.0, angle_deg=45.0)]
    entries = [RunEntry("bend", 99.9, 99.9, 45.0),  # ... but found before it
               RunEntry("bend", 105.1, 105.1, 45.0)]
    al = align(refs, time_s=t, distance_m=d, entries=entries)
    assert al.status == ("anchor", "anchor", "inconsistent", "anchor")
    assert al.matched == [(3, 1)] and al.unmatched_entries == (0,)
    np.testing.assert_allclose(al.anchor_run_m, [100.0, 105.1, 110.0])


def test_align_refuses_bad_input():
    t, d, _ = run_arrays(10)
    refs = [Reference("marker", 1.0, time_s=0.05)]
    with pytest.raises(ValueError, match=r"^no reference given$"):
        align([], time_s=t, distance_m=d)
    with pytest.raises(ValueError, match=r"^time_s and distance_m must be given together$"):
        align(refs, time_s=t)
    with pytest.raises(ValueError, match=r"^time_s must not decrease$"):
        align(refs, time_s=t[::-1], distance_m=d)
    with pytest.raises(ValueError, match=re.escape(
            "reference 0 (marker, line 0) is located by time_s: pass time_s and "
            "distance_m")):
        align(refs)
    with pytest.raises(ValueError, match=re.escape(
            "none of the 2 references could be used: 1 outside the run's time span, 0 not "
            "among its records, 0 inconsistent or outliers, the others unmatched by the "
            "run's 0 entries")):
        align([Reference("marker", 1.0, time_s=99.0), Reference("bend", 3.0)], time_s=t,
              distance_m=d)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"tolerance_m": 0}, "tolerance_m must be a positive number, not 0"),
    ({"angle_tolerance_deg": float("nan")},
     "angle_tolerance_deg must be a positive number, not nan"),
    ({"max_scale_error": 1.0}, "max_scale_error must be in [0, 1), not 1.0"),
    ({"outlier_rel": -0.1}, "outlier_rel must be in [0, 1), not -0.1"),
    ({"tolerance_m": 3.0}, "coarse_tolerance_m (2) must not be below tolerance_m (3)"),
    ({"min_extrapolation_m": -1}, "min_extrapolation_m must be a non-negative number, "
                                  "not -1"),
])
def test_params_are_checked(kwargs, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        AlignParams(**kwargs)


# ------------------------------------------------------------------ the CSV

GOOD = """# as-built of line 7
kind,chainage_m,time_s,angle_deg,direction_deg,name,end_chainage_m,sample
marker,1000.0,12.5,,,AGM 1,,
bend,1012.25,,45,90,"elbow, 1",1012.55,
weld,1020,,,,,,344
"""


def test_a_good_file_reads():
    refs = parse_references(GOOD, "line7.csv")
    assert refs.rows == 3 and refs.rejected == 0
    m, b, w = refs.references
    assert m == Reference("marker", 1000.0, time_s=12.5, name="AGM 1", line=3)
    assert b == Reference("bend", 1012.25, end_chainage_m=1012.55, angle_deg=45.0,
                          direction_deg=90.0, name="elbow, 1", line=4)
    assert b.position_m == pytest.approx(1012.4)
    assert w == Reference("weld", 1020.0, sample=344, line=5)


def test_a_surveyed_position_is_three_coordinates_or_none():
    text = "kind,chainage_m,time_s,x_m,y_m,z_m\nmarker,10,1,1.5,-2,0.25\nmarker,20,2,,,\n"
    a, b = parse_references(text, "s.csv").references
    assert a.xyz_m == (1.5, -2.0, 0.25) and b.xyz_m is None
    with pytest.raises(ReferenceFileError) as e:
        parse_references("kind,chainage_m,time_s,x_m,y_m,z_m\nmarker,10,1,1,,2\n", "s.csv")
    assert str(e.value) == ("s.csv:2: x_m, y_m and z_m go together (a surveyed position), "
                            "not one without the others")
    with pytest.raises(ReferenceFileError) as e:
        parse_references("kind,chainage_m,time_s,x_m,y_m,z_m\nmarker,10,1,1,a,2\n", "s.csv")
    assert str(e.value) == "s.csv:2: y_m is not a number: 'a'"


def test_the_csv_round_trips(tmp_path):
    refs = parse_references(GOOD).references
    path = tmp_path / "refs.csv"
    path.write_text(references_csv(refs))
    back = read_references(path).references
    assert [r.to_dict() | {"line": 0} for r in back] == [r.to_dict() | {"line": 0}
                                                          for r in refs]


HEADER = "kind,chainage_m,time_s,angle_deg,direction_deg,end_chainage_m,sample,name"


@pytest.mark.parametrize(("row", "message"), [
    ("marker,1,2,,,,", "f.csv:2: 7 cells, the header has 8"),
    ("pig,1,,,,,,", "f.csv:2: unknown kind 'pig' (kinds: marker, weld, bend, valve, "
                    "flange, tee, launch, receive, other)"),
    ("marker,,1,,,,,", "f.csv:2: chainage_m is empty"),
    ("marker,1e3x,1,,,,,", "f.csv:2: chainage_m is not a number: '1e3x'"),
    ("marker,nan,1,,,,,", "f.csv:2: chainage_m is not a number: 'nan'"),
    ("marker,1e999,1,,,,,", "f.csv:2: chainage_m is out of range: '1e999'"),
    ("marker,1,-2,,,,,", "f.csv:2: time_s must not be negative, not -2"),
    ("weld,1,,,,,1.5,", "f.csv:2: sample is not a non-negative integer: '1.5'"),
    ("weld,1,,30,,,,", "f.csv:2: angle_deg, direction_deg and end_chainage_m are for "
                       "bends only, not for a weld"),
    ("bend,1,,0,,,,", "f.csv:2: angle_deg must be in (0, 180], not 0"),
    ("bend,1,,30,360,,,", "f.csv:2: direction_deg must be in [0, 360), not 360"),
    ("bend,5,,30,,4,,", "f.csv:2: end_chainage_m 4 is not after chainage_m 5"),
    ('marker,1,2,,,,,"AGM', "f.csv:2: bad CSV quoting (unexpected end of data)"),
])
def test_bad_rows_are_refused_with_their_line(row, message):
    with pytest.raises(ReferenceFileError, match=f"^{re.escape(message)}$"):
        parse_references(HEADER + "\n" + row + "\n", "f.csv")
    # non-strict: the row is counted and skipped, the good one kept
    text = HEADER + "\nmarker,5,1,,,,,A\n" + row + "\n"
    got = parse_references(text, "f.csv", strict=False)
    assert got.errors == (message.replace("f.csv:2", "f.csv:3"),)
    assert got.references == (Reference("marker", 5.0, time_s=1.0, name="A", line=2),)
    assert got.rows == 2


@pytest.mark.parametrize(("text", "message"), [
    ("", "f.csv: no header row (columns: " + ", ".join(COLUMNS) + ")"),
    ("# only a comment\n\n", "f.csv: no header row (columns: " + ", ".join(COLUMNS) + ")"),
    ("kind,chainage,time_s\n", "f.csv:1: unknown column 'chainage' (columns: "
                               + ", ".join(COLUMNS) + ")"),
    ("kind,chainage_m,kind\n", "f.csv:1: column 'kind' appears twice"),
    ("\nkind,time_s\n", "f.csv:2: the header has no 'chainage_m' column"),
])
def test_bad_headers_are_refused(text, message):
    for strict in (True, False):
        with pytest.raises(ReferenceFileError, match=f"^{re.escape(message)}$"):
            parse_references(text, "f.csv", strict=strict)


def test_unreadable_files_are_one_line_errors(tmp_path):
    with pytest.raises(ReferenceFileError, match=f"^{re.escape(str(tmp_path / 'no.csv'))}: "
                                                 "No such file or directory$"):
        read_references(tmp_path / "no.csv")
    p = tmp_path / "bin.csv"
    p.write_bytes(b"kind,chainage_m\nmarker,\xff\n")
    with pytest.raises(ReferenceFileError, match=f"^{re.escape(str(p))}: not UTF-8 text "
                                                 r"\(byte 23\)$"):
        read_references(p)


reference_st = st.builds(
    Reference,
    kind=st.sampled_from(["marker", "weld", "valve"]),
    chainage_m=st.floats(-1e6, 1e6, allow_nan=False),
    time_s=st.one_of(st.none(), st.floats(0, 1e5, allow_nan=False)),
    sample=st.one_of(st.none(), st.integers(0, 2**40)),
    name=st.text(st.characters(codec="utf-8", exclude_characters="\r\n\x1c\x1d\x1e\x85"
                               "\u2028\u2029\x0b\x0c"), max_size=8).map(str.strip),
    xyz_m=st.one_of(st.none(), st.tuples(*[st.floats(-1e5, 1e5, allow_nan=False)] * 3)),
) | st.builds(
    Reference, kind=st.just("bend"), chainage_m=st.floats(0, 1e5, allow_nan=False),
    angle_deg=st.one_of(st.none(), st.floats(0.5, 180, allow_nan=False)),
    direction_deg=st.one_of(st.none(), st.floats(0, 359.9, allow_nan=False)))

#: Damage that always makes a row invalid, as (name, function of the row's cells).
DAMAGE = [
    lambda c: c[:-1],                                    # a cell missing
    lambda c: [*c, "x"],                                 # a cell too many
    lambda c: ["nope", *c[1:]],                          # an unknown kind
    lambda c: [c[0], "", *c[2:]],                        # no chainage
    lambda c: [c[0], c[1] + "m", *c[2:]],                # a unit in a number
    lambda c: [c[0], "inf", *c[2:]],                     # infinite chainage
    lambda c: [c[0], c[1], "-1", *c[3:]],                # a negative time
    lambda c: [*c[:-3], "1.5", "", ""],                  # x without y and z
]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(refs=st.lists(reference_st, min_size=1, max_size=12), data=st.data())
def test_damaged_rows_are_reported_and_good_rows_kept_exactly(refs, data):
    lines = references_csv(refs).splitlines()
    header, rows = lines[0], lines[1:]
    hit = data.draw(st.sets(st.integers(0, len(rows) - 1), max_size=len(rows)))
    out = [header]
    for k, row in enumerate(rows):
        if k in hit:
            cells = next(csv.reader([row]))
            f = data.draw(st.sampled_from(DAMAGE))
            out.append(",".join(f(cells)))
        else:
            out.append(row)
    got = parse_references("\n".join(out) + "\n", "d.csv", strict=False)
    assert got.rows == len(rows)
    assert [int(e.split(":")[1]) for e in got.errors] == [k + 2 for k in sorted(hit)]
    kept = [r for k, r in enumerate(refs) if k not in hit]
    assert [r.to_dict() | {"line": 0} for r in got.references] == \
        [r.to_dict() | {"line": 0} for r in kept]
    assert [r.line for r in got.references] == [k + 2 for k in range(len(rows))
                                                if k not in hit]
    if hit:
        with pytest.raises(ReferenceFileError, match=rf"^d\.csv:{min(hit) + 2}: "):
            parse_references("\n".join(out) + "\n", "d.csv")


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=300))
def test_any_text_gives_references_or_a_reference_error(text):
    try:
        got = parse_references("kind,chainage_m,time_s,name\n" + text, strict=False)
    except ReferenceFileError:
        return
    for r in got.references:
        assert r.kind in ("marker", "weld", "bend", "valve", "flange", "tee", "launch",
                          "receive", "other")
        assert math.isfinite(r.chainage_m)
        assert r.time_s is None or (math.isfinite(r.time_s) and r.time_s >= 0)
    assert got.rows == len(got.references) + got.rejected


# ------------------------------------------------------------------ outputs


def test_outputs_are_json_and_csv(tmp_path):
    t, d, _ = run_arrays()
    refs = [Reference("marker", 500.0 + x, time_s=float(t[int(x * 100)]), name=f"M{x:g}")
            for x in (20.0, 80.0, 150.0)] + [Reference("marker", 1.0, time_s=1e6)]
    al = align(refs, time_s=t, distance_m=d)
    js = json.loads(al.write_json(tmp_path / "a.json").read_text())
    assert js["anchors"] == 3 and js["status_counts"] == {"anchor": 3, "outside": 1}
    assert js["reference_rows"][3]["run_m"] is None
    rows = (tmp_path / "a.csv")
    lines = al.write_csv(rows).read_text().splitlines()
    assert lines[0] == ",".join(al.CSV_COLUMNS)
    assert lines[4].split(",")[8] == "outside" and lines[4].split(",")[11] == ""
    spans = al.write_spans_csv(tmp_path / "s.csv").read_text().splitlines()
    assert len(spans) == 3 and spans[0].startswith("span,start_chainage_m")


# ------------------------------------------------------------------ a simulated run


@pytest.fixture(scope="module")
def paper_lap():
    """One lap of the paper circuit, recorded, written, decoded and analysed as
    bench/accuracy.py does (through bench/alignment_accuracy.py's ``analyse``)."""
    from accuracy import RunSpec
    from alignment_accuracy import analyse

    return analyse(RunSpec("paper-test-circuit", laps=1, odometers=3, slip="paper", seed=3))


@pytest.mark.parametrize("distance", ["cnts", "robust"])
def test_a_simulated_lap_is_exact_at_its_markers(paper_lap, distance):
    """Markers every 5 m located by their true passage time: the aligned distance at
    each marker is its chainage, and at every record within one sample's travel plus
    the slip of the span between markers (bounded by the unaligned error's change)."""
    result, _ = paper_lap
    d = analysis_distance(result, distance)
    true = result.distance.truth_m
    times = np.interp(np.arange(5.0, true[-1], 5.0), true, result.distance.time_s)
    refs = [Reference("marker", 100.0 + float(np.interp(x, result.distance.time_s, true)),
                      time_s=float(x)) for x in times]
    al = align_analysis(result, refs, distance=distance)
    assert al.status == ("anchor",) * len(refs)
    at = al.apply(np.interp(times, result.distance.time_s, d))
    np.testing.assert_allclose(at, [r.chainage_m for r in refs], atol=1e-9)
    err = al.apply(d) - (true + 100.0)
    raw = d - true
    inside = (true > al.anchor_chainage_m[0] - 100) & (true < al.anchor_chainage_m[-1] - 100)
    # between markers the map can only do better than the run's own error drift
    # over a span, plus one record's step
    span_drift = max(np.ptp(raw[(true >= a - 100) & (true <= b - 100)])
                     for a, b in zip(al.anchor_chainage_m[:-1], al.anchor_chainage_m[1:],
                                     strict=True))
    step = float(np.max(np.abs(np.diff(d))))
    assert np.max(np.abs(err[inside])) <= span_drift + step


def test_bend_entries_follow_the_distance(paper_lap):
    result, _ = paper_lap
    for name in ("robust", "cnts"):
        d = analysis_distance(result, name)
        entries = bend_entries(result.bends, d)
        for b, e in zip(result.bends, entries, strict=True):
            assert e.start_m == (d[b.first - 1] if b.first else 0.0) and e.end_m == d[b.last]
            assert e.angle_deg == pytest.approx(b.imu_turn_deg)
    # the bend list is placed on the analysis' chainage
    np.testing.assert_array_equal(analysis_distance(result, "chainage"), result.chainage_m)
    cnts = bend_entries(result.bends, angle="odometer")
    assert [(e.start_m, e.end_m, e.angle_deg) for e in cnts] == \
        [(b.start_m, b.end_m, b.angle_deg) for b in result.bends]
    with pytest.raises(ValueError, match=r"^angle must be 'imu' or 'odometer', not 'x'$"):
        bend_entries(result.bends, angle="x")
    with pytest.raises(ValueError,
                       match=r"^distance must be 'robust', 'cnts' or 'chainage', not 'x'$"):
        analysis_distance(result, "x")


def test_the_benchmark_measures_against_the_truth(paper_lap):
    """bench/alignment_accuracy.py on the lap: references where the truth says, the
    errors measured from the truth, the section rendered."""
    from alignment_accuracy import RefSpec, Row, measure_alignment, references, section

    result, truth = paper_lap
    rs = RefSpec("markers", marker_every_m=5.0, bends=True, drop=2, time_jitter_s=0.0,
                 perturb_m=0.0, chainage_offset_m=1000.0)
    refs, true_at = references(truth, rs)
    markers = [r for r in refs if r.kind == "marker"]
    elbows = [f for f in truth.features if f.kind == "elbow"]
    assert len(markers) == int(truth.total_distance_m // 5.0)
    assert len(refs) == len(markers) + len(elbows) - 2
    d0 = float(truth.distance_m[0])
    for r, s in zip(markers, true_at, strict=False):
        assert r.chainage_m == pytest.approx(1000.0 + s, abs=1e-9)
        assert np.interp(r.time_s, truth.time_s, truth.distance_m) - d0 == \
            pytest.approx(s, abs=1e-6)
    al, m = measure_alignment(result, truth, refs, true_at, distance="robust",
                              offset_m=1000.0)
    # the markers are exact, so the worst error at the references is a bend's
    assert m["at_ref_max_m"] < m["unaligned_max_m"]
    assert m["between_max_m"] >= 0 and len(al.anchors) >= len(markers)
    row = Row(run="paper circuit, 1 laps, slip paper, 3 odometers, seed 3", refs=rs.name,
              distance="bend-corrected", references=len(refs), anchors=len(al.anchors),
              unmatched_references=0, unmatched_entries=0, entries=len(al.entries),
              flagged_spans=0, seconds=0.0, **m)
    text = section([row, row], "cmd")
    assert "Command: `cmd`" in text
    assert f"| paper circuit, 1 laps, slip paper, 3 odometers | markers | bend-corrected | 2 | " \
           f"{2 * len(al.anchors)} / {2 * len(refs)} |" in text
