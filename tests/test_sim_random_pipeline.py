"""sim.random_pipeline: random open lines, their specs, the bend table, runs through them."""

# Ref: ASME B16.9 (1.5 x NPS long-radius elbows), ASME B16.10 (10 in class 150 gate valve,
# Ref:   330 mm face to face), ASME B36.10M (NPS 4 and 6 schedule 40 bores, 102.3 and
# Ref:   154.1 mm, as in the paper circuit); docs/simulator.md ("Random pipelines").

import collections
import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from odoscope.host.cli import main
from odoscope.host.truth import Truth, truth_path_for
from odoscope.sim import golden
from odoscope.sim.pig import simulate_run
from odoscope.sim.pipeline import (
    FEATURE_KINDS,
    Pipeline,
    PipelineError,
    load_pipeline,
    paper_test_circuit,
)
from odoscope.sim.random_pipeline import (
    KINDS,
    MAX_ELEVATION_DEG,
    bend_table,
    from_spec,
    nominal_diameter_m,
    parse_spec,
    random_pipeline,
    spec_name,
)

SEEDS = range(8)
D = 10 * 0.0254  # NPS 10: 1.5 D = 0.381 m, the paper's elbows
STANDARD_ANGLES = (11.25, 22.5, 30.0, 45.0, 60.0, 90.0)


@pytest.fixture(scope="module")
def lines() -> dict[int, Pipeline]:
    return {s: random_pipeline(s) for s in SEEDS}


def _is_fitting(sec) -> bool:
    return sec.radius_m <= 5 * D + 1e-9


def test_same_seed_same_json_other_seeds_differ(lines):
    assert random_pipeline(5).to_json() == lines[5].to_json()
    assert load_pipeline("random:5").to_json() == lines[5].to_json()
    assert load_pipeline("random:5:300").to_json() == lines[5].to_json()
    assert len({p.to_json() for p in lines.values()}) == len(SEEDS)
    short = load_pipeline("random:5:40")
    assert short.to_json() == random_pipeline(5, 40.0).to_json()
    assert short.name == "random:5:40" and lines[5].name == "random:5"
    assert "seed 5" in lines[5].description and "S-bends" in lines[5].description
    assert random_pipeline(5, name="x").name == "x"


def test_spec_names_round_trip():
    assert spec_name(3) == "random:3"
    assert spec_name(3, 40.0) == "random:3:40"
    assert spec_name(3, 123.456789) == "random:3:123.456789"
    assert spec_name(3, 1 / 3 * 300) == "random:3:100"
    for seed, length in ((0, 300.0), (9, 40.0), (12, 123.456789), (2**70, 1e5)):
        assert parse_spec(spec_name(seed, length)) == (seed, length)
    assert from_spec("random:12:123.456789").name == "random:12:123.456789"


def test_generated_lines_pass_the_pipeline_parser(lines):
    for p in lines.values():
        assert not p.closed
        back = Pipeline.from_dict(json.loads(p.to_json()))
        assert back.to_dict() == p.to_dict()
        assert (p.outer_diameter_m, p.wall_thickness_m) == (0.27305, 0.00927)


@pytest.mark.parametrize("length", [40.0, 57.5, 300.0, 1234.5])
def test_length_is_the_asked_length(length):
    p = random_pipeline(21, length)
    assert abs(p.length_m - length) < 1e-5
    assert p.sections[0].kind == p.sections[-1].kind == "straight"
    assert len(p.elbows) >= 1


@pytest.mark.parametrize(("nps", "od_in", "wall_in"), [(4, 4.5, 0.237), (24, 24.0, 0.688)])
def test_other_pipe_sizes(nps, od_in, wall_in):
    p = random_pipeline(2, 200.0, nps=nps)
    assert p.outer_diameter_m == pytest.approx(od_in * 0.0254, abs=1e-5)
    assert p.wall_thickness_m == pytest.approx(wall_in * 0.0254, abs=1e-5)
    table = bend_table(p)
    assert nominal_diameter_m(p.outer_diameter_m) == pytest.approx(nps * 0.0254)
    assert all(b.radius_d == pytest.approx(b.radius_m / (nps * 0.0254), abs=1e-6)
               for b in table)
    assert all(f.size_in <= 0.6 * nps for f in p.features if f.kind == "branch")
    # the same seed draws the same bends, scaled by the size (until the end of the line,
    # where the bends' lengths decide whether one more fits)
    ten = bend_table(random_pipeline(2, 200.0))
    n = min(len(table), len(ten)) - 1
    assert n >= 3
    assert [(b.kind, b.angle_deg, b.radius_d) for b in table[:n]] == \
        [(b.kind, b.angle_deg, b.radius_d) for b in ten[:n]]


def test_every_kind_appears_over_a_few_seeds(lines):
    tables = [bend_table(p) for p in lines.values()]
    bends = [b for t in tables for b in t]
    assert {b.kind for b in bends} == set(KINDS)
    assert {f.kind for p in lines.values() for f in p.features} == set(FEATURE_KINDS)
    assert any(b.out_of_plane for b in bends) and any(not b.out_of_plane for b in bends)
    seconds = [b for b in bends if b.name.endswith(".2")]
    s_spools = {b.spool_before_m > 0 for b in seconds if b.kind == "s-bend"}
    assert s_spools == {True, False}
    assert {b.fitting for b in bends if b.kind in ("s-bend", "3d bend")} == \
        {"elbow", "field bend"}
    rolled = {round((b.direction_deg - a.direction_deg) % 360) for t in tables
              for a, b in itertools.pairwise(t)
              if b.kind == "back-to-back" and b.name.endswith(".2")}
    assert 0 in rolled and rolled & {90, 270}
    angles = collections.Counter(b.angle_deg for b in bends if b.fitting == "elbow")
    assert {a for a, _ in angles.most_common(2)} == {45.0, 90.0}
    assert len(angles) >= 5


def test_sections_stay_in_their_ranges(lines):
    for p in lines.values():
        groups: dict[str, list] = collections.defaultdict(list)
        for i, sec in enumerate(p.sections):
            kind, _, rest = sec.name.rpartition(" ")
            if sec.kind == "straight":
                if sec.name.startswith("straight "):
                    assert 2.0 <= sec.length_m <= 30.0, sec
                else:
                    assert sec.name.startswith("spool of s-bend ")
                    assert 0.2 <= sec.length_m <= 2.0
                continue
            if _is_fitting(sec):
                assert min(abs(sec.radius_m / D - r) for r in (1.5, 3.0, 5.0)) < 1e-6, sec
                assert sec.angle_deg in STANDARD_ANGLES, sec
            else:
                assert 10.0 - 1e-6 <= sec.radius_m / D <= 40.0 + 1e-6, sec
                assert 5.0 <= sec.angle_deg <= 25.0, sec
            groups[f"{kind} {rest.split('.')[0]}"].append((i, sec))
        for label, members in groups.items():
            kind = label.rsplit(" ", 1)[0]
            first_i, first = members[0]
            assert p.sections[first_i - 1].name.startswith("straight ")
            dirs = [sec.direction_deg % 360 for _, sec in members]
            if kind in ("elbow", "field bend"):
                assert len(members) == 1 and dirs[0] in (0.0, 180.0)
                assert _is_fitting(first) == (kind == "elbow")
            elif kind == "3d bend":
                assert len(members) == 1
                assert min(dirs[0] % 180, 180 - dirs[0] % 180) >= 15.0 - 1e-9
            elif kind == "s-bend":
                (i1, a), (i2, b) = members
                assert (a.angle_deg, a.radius_m) == (b.angle_deg, b.radius_m)
                assert (b.direction_deg - a.direction_deg) % 360 == pytest.approx(180)
                assert i2 - i1 in (1, 2)
            else:
                assert kind == "back-to-back"
                (i1, a), (i2, b) = members
                assert i2 == i1 + 1 and _is_fitting(a) and a.radius_m == b.radius_m
                assert round((b.direction_deg - a.direction_deg) % 360) in (0, 90, 270)
        s = np.linspace(0.0, p.length_m, 40001)
        elevation = np.degrees(np.arcsin(np.abs(p.tangent(s)[:, 2])))
        assert elevation.max() <= MAX_ELEVATION_DEG + 1e-6


def test_features_sit_where_pipe_has_them(lines):
    for p in lines.values():
        starts = p.section_starts_m
        feats = p.features
        joints = {round(f.s_m, 6): f.kind for f in feats if f.kind in ("weld", "flange")}
        fitting_ends = set()
        for i, sec in enumerate(p.sections):
            if sec.kind == "elbow" and _is_fitting(sec):
                fitting_ends |= {round(float(starts[i]), 6), round(float(starts[i + 1]), 6)}
        assert fitting_ends <= set(joints)
        mains = [(float(starts[i]), float(starts[i + 1])) for i, sec in enumerate(p.sections)
                 if sec.name.startswith("straight ")]
        field = [(float(starts[i]), float(starts[i + 1])) for i, sec in enumerate(p.sections)
                 if sec.kind == "elbow" and not _is_fitting(sec)]
        for f in feats:
            if f.kind == "weld":
                assert not any(a - 0.5 + 1e-6 < f.s_m < b + 0.5 - 1e-6 for a, b in field), f
            if f.kind in ("valve", "branch"):
                assert any(a + 1.0 <= f.s_m and f.end_m <= b - 1.0 for a, b in mains), f
            if f.kind == "valve":
                assert f.length_m == 0.330 and f.size_in == 10
                assert joints[round(f.s_m, 6)] == joints[round(f.end_m, 6)] == "flange"
            if f.kind == "branch":
                assert f.size_in in (2, 3, 4, 6) and f.azimuth_deg in (0, 90, 180, 270)
                assert f.length_m == {2: 0.0525, 3: 0.0779, 4: 0.1023, 6: 0.1541}[f.size_in]
                others = [g for g in feats if g is not f]
                assert all(g.s_m >= f.end_m + 0.5 - 1e-6 or g.end_m <= f.s_m - 0.5 + 1e-6
                           for g in others)
        # girth welds: 11-13 m after the previous joint (pushed past field bends and
        # branches), more than 1 m before the next one
        points = sorted(joints)
        girth = [s for s in points if s not in fitting_ends and joints[s] == "weld"
                 and not any(abs(s - g.s_m) < 1e-6 or abs(s - g.end_m) < 1e-6
                             for g in feats if g.kind == "valve")]
        blocked = field + [(g.s_m, g.end_m) for g in feats if g.kind in ("branch", "valve")]
        for s in girth:
            k = points.index(s)
            prev = points[k - 1] if k else 0.0
            push = sum(b - a + 1.0 for a, b in blocked if b > prev - 0.5 and a < s + 0.5)
            assert 11.0 - 1e-6 <= s - prev <= 13.0 + push + 1e-6, (p.name, s, prev)
            if k + 1 < len(points):
                assert points[k + 1] - s > 1.0
        for prev, nxt in itertools.pairwise([0.0, *points, p.length_m]):
            push = sum(b - a + 1.0 for a, b in blocked if b > prev - 0.5 and a < nxt + 0.5)
            assert nxt - prev <= 13.0 + 1.0 + push + 1e-6, (p.name, prev, nxt)


def test_bend_table(lines):
    p = lines[3]
    table = bend_table(p)
    assert [(b.section, b.start_m, b.end_m) for b in table] == \
        [(i, a, b) for i, _, a, b in p.elbows]
    for b in table:
        sec = p.sections[b.section]
        assert b.radius_d == pytest.approx(sec.radius_m / D, abs=1e-6)
        assert (b.angle_deg, b.radius_m, b.name) == (sec.angle_deg, sec.radius_m, sec.name)
        assert b.fitting == ("elbow" if _is_fitting(sec) else "field bend")
        assert b.to_dict()["fitting"] == b.fitting
    gaps = np.diff([0.0] + [x for b in table for x in (b.start_m, b.end_m)])[::2]
    assert np.allclose([b.spool_before_m for b in table], gaps)
    paper = bend_table(paper_test_circuit())
    assert len(paper) == 8 and {b.kind for b in paper} == {"bend"}
    assert all(b.radius_d == pytest.approx(1.5) and not b.out_of_plane for b in paper)
    assert nominal_diameter_m(0.1143) == pytest.approx(0.1016)
    assert nominal_diameter_m(0.3) == 0.3 and math.isnan(nominal_diameter_m(0.0))


@pytest.mark.parametrize(("args", "kwargs", "message"), [
    ((-1,), {}, "random pipeline: seed must be a non-negative integer, not -1"),
    ((1.5,), {}, "random pipeline: seed must be a non-negative integer, not 1.5"),
    ((True,), {}, "random pipeline: seed must be a non-negative integer, not True"),
    ((1, 39.9), {}, "random pipeline: length_m must be in 40..100000 m, not 39.9"),
    ((1, math.nan), {}, "random pipeline: length_m must be in 40..100000 m, not nan"),
    ((1, "300"), {}, "random pipeline: length_m must be in 40..100000 m, not '300'"),
    ((1,), {"nps": 5}, "random pipeline: nps must be one of 4, 6, 8, 10, 12, 14, 16, 18, "
     "20, 24, not 5"),
])
def test_bad_arguments(args, kwargs, message):
    with pytest.raises(PipelineError) as info:
        random_pipeline(*args, **kwargs)
    assert str(info.value) == message


@pytest.mark.parametrize(("spec", "message"), [
    ("random:x", "random:x: SEED must be a non-negative integer, not 'x' "
     "(random:SEED or random:SEED:LENGTH_M)"),
    ("random:-1", "random:-1: SEED must be a non-negative integer, not '-1' "
     "(random:SEED or random:SEED:LENGTH_M)"),
    ("random:", "random:: SEED must be a non-negative integer, not '' "
     "(random:SEED or random:SEED:LENGTH_M)"),
    ("random:7:abc", "random:7:abc: LENGTH_M must be a number of metres, not 'abc'"),
    ("random:7:", "random:7:: LENGTH_M must be a number of metres, not ''"),
    ("random:7:5", "random:7:5: LENGTH_M must be in 40..100000 m, not 5"),
    ("random:7:inf", "random:7:inf: LENGTH_M must be in 40..100000 m, not inf"),
    ("random:7:40:1", "random:7:40:1: expected random:SEED or random:SEED:LENGTH_M"),
])
def test_bad_specs_give_one_line_errors(spec, message):
    with pytest.raises(PipelineError) as info:
        load_pipeline(spec)
    assert str(info.value) == message
    assert isinstance(info.value, ValueError) and info.value.__cause__ is None


@settings(max_examples=300, deadline=None)
@given(st.one_of(
    st.text(alphabet="0123456789:.-+eE infa_x", max_size=14),
    st.integers(-10**6, 10**6).map(str),
    st.builds(lambda s, m: f"{s}:{m}", st.integers(-10**6, 10**6),
              st.one_of(st.integers(-100, 10**6), st.floats(allow_nan=True,
                                                          allow_infinity=True)))))
def test_spec_parser_takes_good_specs_and_refuses_the_rest(body):
    """Any text after ``random:``: either a valid (seed, length) whose canonical name
    parses back to the same values, or a one-line PipelineError naming the spec."""
    spec = "random:" + body
    try:
        seed, length = parse_spec(spec)
    except PipelineError as e:
        assert str(e).startswith(spec + ": ") and "\n" not in str(e)
        return
    parts = body.split(":")
    assert len(parts) in (1, 2) and parts[0].isdigit() and seed == int(parts[0])
    assert 40.0 <= length <= 100_000.0 and math.isfinite(length)
    assert length == (float(parts[1]) if len(parts) == 2 else 300.0)
    assert parse_spec(spec_name(seed, length)) == (seed, length)


def test_a_run_through_a_short_random_line():
    pipe = random_pipeline(11, 40.0)
    run = simulate_run(pipe, laps=1, n_odometers=3, slip="paper", seed=2)
    truth = run.truth
    assert truth.total_distance_m == pytest.approx(pipe.length_m, abs=1e-9)
    assert truth.meta["circuit"] == "random:11:40"
    elbows = [f for f in truth.features if f.kind == "elbow"]
    assert [(f.start_m, f.end_m, f.angle_deg, f.radius_m, f.direction_deg) for f in elbows] \
        == [(b.start_m, b.end_m, b.angle_deg, b.radius_m, b.direction_deg)
            for b in bend_table(pipe)]
    assert len(truth.features) - len(elbows) == len(pipe.features)
    records = golden.run(run.header, run.counts, run.imu)
    assert len(records) > 0
    # no wheel rolls more than its path, and the truth's curvature is the pipeline's
    assert np.all(truth.counted_distance_m <= truth.wheel_distance_m + 1e-9)
    assert np.array_equal(truth.curvature, pipe.curvature(truth.distance_m))
    with pytest.raises(ValueError, match="'random:11:40' is open: laps must be 1, not 2"):
        simulate_run(pipe, laps=2)


@pytest.mark.parametrize("laps", [["--laps", "1"], []])  # an open line: 1 lap by default
def test_cli_simulates_a_random_line(tmp_path, capsys, laps):
    img = tmp_path / "r.img"
    assert main(["simulate", "--circuit", "random:7:40", *laps, "-o", str(img)]) == 0
    assert capsys.readouterr().out.startswith(f"wrote {img}: ")
    truth = Truth.load(truth_path_for(img))
    assert truth.meta["circuit"] == "random:7:40"
    assert truth.total_distance_m == pytest.approx(40.0, abs=1e-5)
    assert img.stat().st_size > 0


@pytest.mark.parametrize(("argv", "message"), [
    (["--circuit", "random:x", "--laps", "1"],
     "odoscope: error: random:x: SEED must be a non-negative integer, not 'x' "
     "(random:SEED or random:SEED:LENGTH_M)\n"),
    (["--circuit", "random:7:5", "--laps", "1"],
     "odoscope: error: random:7:5: LENGTH_M must be in 40..100000 m, not 5\n"),
    (["--circuit", "random:7:40", "--laps", "10"],
     "odoscope: error: pipeline 'random:7:40' is open: laps must be 1, not 10\n"),
])
def test_cli_bad_random_specs(tmp_path, capsys, argv, message):
    assert main(["simulate", *argv, "-o", str(tmp_path / "x.img")]) == 2
    assert capsys.readouterr().err == message
    assert not (tmp_path / "x.img").exists()
