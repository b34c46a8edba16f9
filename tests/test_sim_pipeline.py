"""sim.pipeline: geometry of straights and elbows, the paper circuit, JSON loading."""

# Ref: paper Table 4 and sec. 2.3.3 (the test circuit); eqs. (3)-(6) (elbow arc).

import json
import math

import numpy as np
import pytest

from odoscope.sim.pipeline import (
    CIRCUITS_DIR,
    PAPER_TABLE4_STRAIGHTS,
    PipeFeature,
    Pipeline,
    PipelineError,
    Section,
    _paper_circuit_built,
    derive_paper_straights,
    load_pipeline,
    paper_test_circuit,
)

R = 0.381


@pytest.fixture(scope="module")
def paper() -> Pipeline:
    return paper_test_circuit()


def test_paper_lap_length_is_table4_mean_total(paper):
    assert paper.length_m == pytest.approx(22.46, abs=1e-5)


def test_paper_has_8_straights_and_8_elbows_of_45_deg(paper):
    kinds = [s.kind for s in paper.sections]
    assert kinds == ["straight", "elbow"] * 8
    for _, sec, a, b in paper.elbows:
        assert sec.angle_deg == 45.0
        assert sec.radius_m == pytest.approx(R)
        assert b - a == pytest.approx(math.pi / 4 * R)
    assert paper.outer_diameter_m == pytest.approx(0.27305)
    assert paper.wall_thickness_m == pytest.approx(0.00927)


def test_paper_straights_stay_close_to_table4():
    got = np.array(derive_paper_straights())
    table = np.array(PAPER_TABLE4_STRAIGHTS)
    assert np.max(np.abs(got - table)) < 0.085
    assert np.max(np.abs(got - table) / table) < 0.03


def test_paper_loop_closes_in_position_and_heading(paper):
    gap, turn = paper.closure_error()
    assert gap < 1e-3
    assert turn < 1e-6
    end = paper.position(np.array([paper.length_m - 1e-12]))[0]
    assert np.linalg.norm(end - paper.position(0.0)) < 1e-3
    t0, t1 = paper.tangent(0.0), paper.tangent(np.array([paper.length_m]))[0]
    assert np.dot(t0, t1) == pytest.approx(1.0, abs=1e-12)


def test_paper_loop_is_counter_clockwise_in_the_xy_plane(paper):
    s = np.linspace(0, paper.length_m, 20001)
    p = paper.position(s)
    assert np.max(np.abs(p[:, 2])) < 1e-12
    x, y = p[:, 0], p[:, 1]
    area = 0.5 * np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])
    assert area > 0  # counter-clockwise
    yaw = np.degrees(np.unwrap(np.arctan2(paper.tangent(s)[:, 1], paper.tangent(s)[:, 0])))
    assert yaw[-1] - yaw[0] == pytest.approx(360.0, abs=1e-6)


def test_shipped_json_is_the_derived_circuit(paper):
    built = _paper_circuit_built()
    assert paper.to_dict() == json.loads(built.to_json())
    assert (CIRCUITS_DIR / "paper-test-circuit.json").read_text() == built.to_json()


def test_paper_features_are_plausible(paper):
    kinds = [f.kind for f in paper.features]
    assert kinds.count("valve") == 2
    assert kinds.count("branch") >= 4
    assert kinds.count("flange") >= 4
    assert kinds.count("weld") == 16
    for f in paper.features:
        if f.kind == "branch":
            assert f.size_in in (4, 6)
            # branches and valves sit on straights
            assert paper.curvature(np.array([f.s_m, f.end_m])).max() == 0


def test_curvature_is_a_vectorised_function_of_s(paper):
    s = np.linspace(0, 3 * paper.length_m, 100001)
    k = paper.curvature(s)
    assert k.shape == s.shape
    assert np.unique(k).tolist() == [0.0, pytest.approx(1 / R)]
    # fraction of curved length = 8 arcs / lap
    assert np.mean(k > 0) == pytest.approx(8 * math.pi / 4 * R / 22.46, abs=1e-3)
    assert np.isnan(paper.bend_direction_deg(1.0))
    _, _, a, _ = paper.elbows[0]
    assert paper.bend_direction_deg(a + 0.1) == 0.0


def test_curvature_matches_the_shape_of_the_centreline(paper):
    s = np.linspace(0.01, paper.length_m - 0.01, 200001)
    t = paper.tangent(s)
    h = s[1] - s[0]
    dt = np.gradient(t, h, axis=0)
    k_num = np.linalg.norm(dt, axis=1)
    k = paper.curvature(s)
    inside = np.ones(len(s), bool)
    for bound in paper.section_starts_m:
        inside &= np.abs(s - bound) > 3 * h
    assert np.allclose(k_num[inside], k[inside], atol=1e-6)
    # the position is the integral of the tangent
    p = paper.position(s)
    chord = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert chord.sum() == pytest.approx(s[-1] - s[0], rel=1e-9)


def test_turning_angle_integrates_curvature_over_laps(paper):
    lap = paper.length_m
    assert paper.turning_angle(np.array([lap, 2 * lap, 2.5 * lap])) == pytest.approx(
        [2 * math.pi, 4 * math.pi, 4 * math.pi + paper.turning_angle(0.5 * lap)])
    s = np.sort(np.random.default_rng(1).uniform(0, 3 * lap, 2000))
    fine = np.linspace(0, 3 * lap, 3_000_001)
    mid = (fine[1:] + fine[:-1]) / 2
    num = np.concatenate([[0], np.cumsum(paper.curvature(mid) * np.diff(fine))])
    assert np.allclose(paper.turning_angle(s), np.interp(s, fine, num), atol=1e-4)
    mom = np.concatenate([[0], np.cumsum(paper.curvature(mid) * mid * np.diff(fine))])
    assert np.allclose(paper.curvature_moment(s), np.interp(s, fine, mom), rtol=1e-5,
                       atol=1e-3)


def test_frame_is_orthonormal_and_parallel_transported():
    pipe = Pipeline("3d", (Section("straight", length_m=1.0),
                           Section("elbow", angle_deg=90, radius_m=0.5, direction_deg=90),
                           Section("straight", length_m=1.0),
                           Section("elbow", angle_deg=60, radius_m=0.4, direction_deg=30),
                           Section("straight", length_m=0.5)))
    s = np.linspace(0, pipe.length_m, 5001)
    _, t, e1, e2 = pipe.frame(s)
    for a, b in ((t, t), (e1, e1), (e2, e2)):
        assert np.allclose(np.sum(a * b, axis=1), 1.0)
    for a, b in ((t, e1), (t, e2), (e1, e2)):
        assert np.allclose(np.sum(a * b, axis=1), 0.0, atol=1e-12)
    # direction 90 is "up": the first elbow turns the horizontal start (+x) to +z
    assert np.allclose(pipe.tangent(np.array([1.0 + math.pi / 4]))[0], [0, 0, 1], atol=1e-12)
    # parallel transport: no twist, d e1/ds has no e2 component
    h = s[1] - s[0]
    de1 = np.gradient(e1, h, axis=0)
    smooth = np.all(np.abs(s[:, None] - pipe.section_starts_m[None, :]) > 2 * h, axis=1)
    assert np.max(np.abs(np.sum(de1 * e2, axis=1)[smooth])) < 1e-6
    assert np.allclose(pipe.position(0.0), 0)


def test_open_pipeline_rejects_s_outside():
    pipe = Pipeline("line", (Section("straight", length_m=2.0),))
    with pytest.raises(ValueError, match="outside the open pipeline"):
        pipe.position(np.array([2.5]))
    assert pipe.position(np.array([1.5]))[0] == pytest.approx([1.5, 0, 0])


def test_json_round_trip(tmp_path, paper):
    path = tmp_path / "c.json"
    paper.save(path)
    again = load_pipeline(path)
    assert again.to_dict() == paper.to_dict()
    assert again.length_m == paper.length_m
    custom = Pipeline("c", (Section("straight", length_m=1.0),
                            Section("elbow", angle_deg=30, radius_m=1.0, direction_deg=200),
                            Section("straight", length_m=1.0)),
                      (PipeFeature("branch", 0.5, 0.1, size_in=6, azimuth_deg=90),),
                      start_heading_deg=30, start_elevation_deg=10)
    custom.save(path)
    back = load_pipeline(str(path))
    assert back.to_dict() == custom.to_dict()
    assert np.allclose(back.position(np.linspace(0, 2.5, 11)),
                       custom.position(np.linspace(0, 2.5, 11)))


def test_feature_position_by_section_and_offset(tmp_path):
    d = {"name": "x", "sections": [{"type": "straight", "length_m": 1.5},
                                   {"type": "straight", "length_m": 2.0}],
         "features": [{"kind": "flange", "section": 1, "offset_m": 0.25}]}
    p = tmp_path / "x.json"
    p.write_text(json.dumps(d))
    assert load_pipeline(p).features[0].s_m == pytest.approx(1.75)


def _write(tmp_path, text: str):
    p = tmp_path / "bad.json"
    p.write_text(text)
    return p


@pytest.mark.parametrize(("text", "message"), [
    ("{", r"bad\.json: not valid JSON \(line 1, column 2: "),
    ("[]", r"bad\.json: the top level must be an object"),
    ('{"sections": []}', r"bad\.json: 'sections' is empty"),
    ('{"name": "x"}', r"bad\.json: missing 'sections'"),
    ('{"sections": [{"type": "bend"}]}',
     r"bad\.json: sections\[0\]: unknown type 'bend' \(straight or elbow\)"),
    ('{"sections": [{"length_m": 1}]}', r"bad\.json: sections\[0\]: missing 'type'"),
    ('{"sections": [{"type": "straight", "lenght_m": 1}]}',
     r"bad\.json: sections\[0\]: unknown key 'lenght_m'"),
    ('{"sections": [{"type": "straight", "length_m": "1"}]}',
     r"bad\.json: sections\[0\]: 'length_m' must be a number, not str '1'"),
    ('{"sections": [{"type": "straight", "length_m": -1}]}',
     r"bad\.json: sections\[0\]: straight length_m must be > 0, not -1\.0"),
    ('{"sections": [{"type": "elbow", "angle_deg": 45}]}',
     r"bad\.json: sections\[0\]: missing 'radius_m'"),
    ('{"sections": [{"type": "elbow", "angle_deg": 200, "radius_m": 1}]}',
     r"bad\.json: sections\[0\]: elbow angle_deg must be in \(0, 180\]"),
    ('{"closed": true, "sections": [{"type": "straight", "length_m": 1}]}',
     r"bad\.json is marked closed but its end is 1000\.0 mm from its start"),
    ('{"sections": [{"type": "straight", "length_m": 1}], '
     '"features": [{"kind": "flange", "s_m": 2}]}',
     r"bad\.json: feature 0 \(flange\): s_m 2\.\.2 m lies outside the pipeline"),
    ('{"sections": [{"type": "straight", "length_m": 1}], '
     '"features": [{"kind": "tee", "s_m": 0.5}]}',
     r"bad\.json: features\[0\]: kind must be one of flange, branch, valve, weld, not 'tee'"),
    ('{"sections": [{"type": "straight", "length_m": 1}], '
     '"features": [{"kind": "weld", "s_m": 0.5, "section": 0}]}',
     r"bad\.json: features\[0\]: give either 's_m' or 'section'"),
    ('{"schema": "other", "sections": []}', r"bad\.json: schema is 'other'"),
    ('{"version": 2, "sections": []}', r"bad\.json: version 2, this reader knows 1"),
    ('{"closed": "yes", "sections": []}', r"bad\.json: 'closed' must be true or false"),
])
def test_bad_json_gives_one_line_value_error(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(PipelineError, match=message) as info:
        load_pipeline(path)
    assert isinstance(info.value, ValueError)
    assert "\n" not in str(info.value)
    assert info.value.__cause__ is None


def test_unknown_name_or_missing_file(tmp_path):
    with pytest.raises(PipelineError, match=r"nope: no such pipeline file, and not a "
                       r"built-in pipeline \(paper-test-circuit\)"):
        load_pipeline("nope")
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(PipelineError, match="no such pipeline file"):
        load_pipeline(tmp_path / "dir.json")
    binary = tmp_path / "b.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(PipelineError, match=r"b\.json: cannot read"):
        load_pipeline(binary)
