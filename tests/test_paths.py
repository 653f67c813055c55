"""Path following on curves and the medium change: the nearest-point geometry of
helixcosim.control.refpath against closed forms, monotone progress, refused waypoints, and the built-in
controllers' targets in the loop (tracker noise and latency on, tracker seeds 1, 2 and 7)."""
from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from helixcosim.control.controllers import ControllerError, PidUnit
from helixcosim.control.pathmetrics import path_metrics
from helixcosim.control.refpath import make_path, parse_waypoints, project, project_many

SEEDS = (1, 2, 7)
CORNER = "0 0, 0.02 0, 0.02 0.02"   # a 90° left turn at (20 mm, 0)


# ------------------------------------------------------------------ geometry
@pytest.mark.parametrize("radius", [0.02, -0.015])
def test_distance_to_an_arc_is_the_closed_form(radius):
    """A point at distance ρ from the arc's centre, within its wedge: e_n = sense (R − ρ), the
    foot on the radius through the point, heading φ + sense π/2, progress R θ."""
    x0, y0 = 0.01, 0.001
    path = make_path(2, y_ref=y0, x_start=x0, radius=radius, sweep=1.2)
    R, sg = abs(radius), math.copysign(1.0, radius)
    c = (x0, y0 + sg * R)
    for theta, rho in ((0.3, R + 0.002), (0.9, R - 0.003), (1.1, R)):
        phi = -sg * math.pi / 2 + sg * theta
        p = (c[0] + rho * math.cos(phi), c[1] + rho * math.sin(phi))
        pr = project(path, *p)
        assert pr.piece == 1
        assert pr.e_n == pytest.approx(sg * (R - rho), abs=1e-15)
        assert abs(pr.e_n) == pytest.approx(abs(math.hypot(p[0] - c[0], p[1] - c[1]) - R), abs=1e-15)
        assert pr.foot == pytest.approx((c[0] + R * math.cos(phi), c[1] + R * math.sin(phi)), abs=1e-15)
        assert pr.heading == pytest.approx(phi + sg * math.pi / 2, abs=1e-12)
        assert pr.s == pytest.approx(R * theta, rel=1e-12)
    # before the arc: the line y = y0; after it: the line along its end tangent
    assert project(path, x0 - 0.005, y0 + 0.001).e_n == pytest.approx(0.001, abs=1e-15)
    end = project(path, 1.0, 1.0 * sg)
    assert end.piece == 2 and end.heading == pytest.approx(sg * 1.2, abs=1e-12)


def test_distance_to_a_polyline_corner():
    """Outside a corner the nearest point is the waypoint (distance |p − v|, the heading turning
    with the direction to p); inside it, the perpendicular to the nearer segment."""
    path = make_path(3, waypoints=CORNER)
    v = (0.02, 0.0)
    for ang in (-0.6, -0.2, -1.3):   # outside: the wedge between the two segments' right normals
        p = (v[0] + 0.003 * math.cos(ang), v[1] + 0.003 * math.sin(ang))
        pr = project(path, *p)
        assert pr.foot == pytest.approx(v, abs=1e-15)
        assert pr.e_n == pytest.approx(-0.003, abs=1e-15)     # to the right of the path
        assert pr.heading == pytest.approx(ang + math.pi / 2, abs=1e-12)
    inside = [(0.017, 0.001), (0.019, 0.0015), (0.0185, 0.004)]
    for p in inside:
        pr = project(path, *p)
        d = min(p[1], v[0] - p[0])   # the nearer of the two segments
        assert pr.e_n == pytest.approx(d, abs=1e-15)
        assert pr.heading == pytest.approx(0.0 if p[1] < v[0] - p[0] else math.pi / 2, abs=1e-15)


def test_nearest_point_of_a_sine_beats_dense_sampling():
    path = make_path(1, y_ref=0.0005, amplitude=0.002, wavelength=0.04, x_start=0.003)
    xs = np.linspace(-0.02, 0.08, 400001)
    ys = 0.0005 + 0.002 * np.sin(2 * np.pi * (xs - 0.003) / 0.04)
    rng = np.random.default_rng(3)
    for px, py in zip(rng.uniform(0, 0.06, 20), rng.uniform(-0.004, 0.004, 20)):
        pr = project(path, px, py)
        brute = np.min(np.hypot(xs - px, ys - py))
        assert pr.distance(px, py) <= brute + 1e-12
        assert abs(pr.e_n) == pytest.approx(pr.distance(px, py), rel=1e-12)
        t = (math.cos(pr.heading), math.sin(pr.heading))
        assert abs((px - pr.foot[0]) * t[0] + (py - pr.foot[1]) * t[1]) < 1e-15   # perpendicular


@pytest.mark.parametrize("kind,kw,p", [(1, {"amplitude": 0.002, "wavelength": 0.04}, (0.011, 0.0007)),
                                       (2, {"x_start": 0.0, "radius": 0.01}, (0.004, 0.002)),
                                       (3, {"waypoints": CORNER}, (0.021, -0.0012))])
def test_projection_derivatives_match_differences(kind, kw, p):
    """∂e_n/∂(x, y) = n and ∂h/∂(x, y) = κ t / (1 − κ e_n) (the corner's 1/ρ) against central
    differences of the projection."""
    path = make_path(kind, **kw)
    pr = project(path, *p)
    d = 1e-8
    for j in range(2):
        dp = np.zeros(2)
        dp[j] = d
        a, b = project(path, *(np.array(p) + dp)), project(path, *(np.array(p) - dp))
        assert (a.e_n - b.e_n) / (2 * d) == pytest.approx(pr.normal[j], rel=1e-6, abs=1e-9)
        assert (a.heading - b.heading) / (2 * d) == pytest.approx(pr.dheading[j], rel=1e-6, abs=1e-6)
    assert any(pr.dheading)


def test_progress_is_monotone_round_a_corner_and_a_hairpin():
    """Searched near the previous piece, the nearest point never goes back to an earlier segment
    (a robot crossing the corner's bisector back and forth) nor jumps ahead to a later leg that
    happens to be nearer (the return leg of a hairpin)."""
    path = make_path(3, waypoints=CORNER)
    x = np.array([0.017, 0.0185, 0.0186, 0.0185, 0.0186, 0.0187, 0.019, 0.0195])
    y = np.array([0.0005, 0.0013, 0.0015, 0.0016, 0.0013, 0.0014, 0.003, 0.006])
    seq = project_many(path, x, y)
    pieces = [p.piece for p in seq]
    assert pieces == sorted(pieces) and pieces[-1] == 2
    # the global nearest point would have gone back to the first segment at sample 4
    assert project(path, x[4], y[4]).piece == 0 and seq[4].piece == 2
    s = [p.s for p in seq]
    assert all(b >= a - 2e-3 for a, b in zip(s, s[1:]))
    hairpin = make_path(3, waypoints="0 0, 0.02 0, 0.02 0.004, 0 0.004")
    first = project(hairpin, 0.004, 0.0)
    near_return = project(hairpin, 0.005, 0.0021, first)
    assert near_return.piece == 0 and near_return.e_n == pytest.approx(0.0021)
    assert project(hairpin, 0.005, 0.0021).piece > 2   # what a global search would have taken


@pytest.mark.parametrize("text,msg", [
    ("0 0, 0.02", "point 1 '0.02' is not two finite numbers"),
    ("0 0", "at least two points"),
    ("0 0, a b", "point 1 'a b' is not two finite numbers"),
    ("0 0, 0 0, 0.02 0", "points 0 and 1 coincide"),
    ("0 0, 0.02 0, 0.01 0", "reverses at point 1"),
    ("0 0, inf 0", "is not two finite numbers"),
    (0.02, "must be a string"),
])
def test_bad_waypoints_are_refused_naming_the_value(text, msg):
    u = PidUnit("controller")
    with pytest.raises(ControllerError) as exc:
        u.initialize({"ref_kind": 3, "waypoints": text}, 0.0)
    assert "controller: waypoints = " + repr(text) in str(exc.value)
    assert msg in str(exc.value)
    with pytest.raises(ControllerError, match=r"waypoints = "):
        parse_waypoints(text)


def test_bad_path_parameters_are_refused():
    for kw, msg in (({"ref_kind": 5}, "ref_kind = 5 must be 0 .line., 1 .sine., 2 .arc. or 3"),
                    ({"ref_kind": 2, "radius": 0.0}, "radius = 0.0 must be a finite non-zero"),
                    ({"ref_kind": 2, "sweep": 4.0}, r"sweep = 4.0 must be in \(0, π\)")):
        with pytest.raises(ControllerError, match=msg):
            PidUnit("controller").initialize(kw, 0.0)


def test_scenario_string_parameters_are_typed():
    """A string is accepted for a Python unit's String parameter only, and named otherwise."""
    from helixcosim.cosim.master import run_scenario
    from helixcosim.cosim.scenario import ScenarioError, parse_scenario, raw_scenario
    d = raw_scenario("turn")
    d["experiment"]["stop"] = 0.05
    d["components"]["controller"]["parameters"]["kp"] = "150"
    with pytest.raises(ScenarioError, match=r"parameters.kp: '150' must be a number or a boolean \(kp is a Real"):
        run_scenario(parse_scenario(d), inprocess=True)
    d["components"]["controller"]["parameters"].update(kp=150.0, waypoints=3.0)
    with pytest.raises(ScenarioError, match=r"parameters.waypoints: 3.0 must be a string"):
        run_scenario(parse_scenario(d), inprocess=True)
    d["components"]["plant"]["parameters"]["eta1"] = "five"
    with pytest.raises(ScenarioError, match="eta1: 'five' must be a number or a boolean"):
        parse_scenario(d)


# ------------------------------------------------------------------ the targets in the loop
#: run length per scenario [s]: the shortest that shows the targets.  The corner is passed at 14 s and
#: the robot needs the rest of the minute to come back (over 45 s the ratios were 4.3-5.2x with
#: max_pitch = 1 rad, measured);
#: the robot enters the gel at 16 s on `line`
STOP = {"curve": 30.0, "turn": 60.0, "line": 30.0}


def _one(job):
    spec, controller, seed, label = job
    from helixcosim.control.closedloop import closed_and_open_scenarios, interface_of, reference_of
    from helixcosim.cosim.master import run_scenario
    scs, data = closed_and_open_scenarios(spec, controller, STOP[spec], {"tracker.seed": seed})
    res = run_scenario(scs[label], inprocess=True)
    assert res.complete, res.error
    m = path_metrics(res.columns, reference_of(data), interface_x=interface_of(data))
    m["progress_steps"] = np.diff(res.columns["controller.ref_piece"]).min()
    return job, m


@pytest.fixture(scope="module")
def loop_metrics():
    """Every run of the targets once: per scenario and seed one open loop (the plan does not
    depend on the controller) and one closed loop per built-in controller, two at a time."""
    jobs = [(sc, None if label == "open" else c, seed, label)
            for sc in STOP for seed in SEEDS
            for c, label in ((None, "open"), ("pid", "closed"), ("lqr", "closed"))]
    with ProcessPoolExecutor(2) as ex:
        return {(sc, c or "open", seed): m for (sc, c, seed, _), m in ex.map(_one, jobs)}


def _ratios(loop_metrics, spec, key="rms_error"):
    return {(c, seed): loop_metrics[(spec, "open", seed)][key] / loop_metrics[(spec, c, seed)][key]
            for c in ("pid", "lqr") for seed in SEEDS}


@pytest.mark.parametrize("spec", ["curve", "turn"])
def test_curved_paths_at_least_one_controller_cuts_fivefold(loop_metrics, spec):
    """Issue 18: on the sine and on the 90° waypoint path at least one built-in controller cuts
    the open loop's RMS error (distance to the nearest point) 5x for each tracker seed, and
    really follows the path (on `turn`: up the second leg, not circling the corner, which the
    open loop's large error would let pass the ratio)."""
    r = _ratios(loop_metrics, spec)
    for seed in SEEDS:
        best = max(("pid", "lqr"), key=lambda c: r[(c, seed)])
        assert r[(best, seed)] >= 5.0, r
        # progress along the path [m]: the sine over 30 s, or the corner at 20 mm and 25 mm up the second leg
        least = 0.8 * loop_metrics[(spec, "open", seed)]["distance_x"] if spec == "curve" else 0.045
        assert loop_metrics[(spec, best, seed)]["progress"] > least, (best, seed, loop_metrics[(spec, best, seed)])
    for c in ("pid", "lqr"):
        for seed in SEEDS:
            assert loop_metrics[(spec, c, seed)]["progress_steps"] >= 0   # the unit's progress too


@pytest.mark.parametrize("spec", ["curve", "turn"])
def test_curved_paths_both_controllers_cut_threefold(loop_metrics, spec):
    """Issue 18: both built-in controllers cut the open loop's RMS error 3x, for each seed (on
    `turn` with anti_windup: without it the PID's integrators wind up while its commands clip at
    the corner, and it made only 2.3x / 2.6x / 3.5x)."""
    r = _ratios(loop_metrics, spec)
    assert min(r.values()) >= 3.0, r


def test_line_meets_the_target_in_the_gel(loop_metrics):
    """Issue 18: on `line` (oil -> gel at x = 48 mm, gain-scheduled) both built-in controllers cut
    the open loop's RMS error 5x overall and in the gel alone."""
    for key in ("rms_error", "rms_error_gel"):
        r = _ratios(loop_metrics, "line", key)
        assert min(r.values()) >= 5.0, (key, r)
    for c in ("open", "pid", "lqr"):
        m = loop_metrics[("line", c, 1)]
        assert m["time_in_gel"] > 10.0 and m["rms_error_oil"] is not None


def test_metrics_document_and_summary_name_units_and_round():
    from helixcosim.control.closedloop import metrics_document, summary_text
    m = {"scenario": "line", "controller_name": "LqrUnit", "stop": 60.0, "tracker_seed": 7, "interface_x": 0.048,
         "closed": {"rms_error": 0.000414259, "max_error": 0.00152, "rms_error_y": 0.0003, "rms_error_z": 0.00028,
                    "settling_time": 12.345, "rms_error_oil": 0.0007, "rms_error_gel": 0.000121},
         "open": {"rms_error": 0.0109671, "max_error": 0.0142, "rms_error_y": 0.007, "rms_error_z": 0.0084,
                  "settling_time": None, "rms_error_oil": 0.005, "rms_error_gel": 0.0124},
         "rms_ratio": 26.4738, "rms_ratio_gel": 102.48}
    doc = metrics_document(m)
    assert doc["closed"]["rms_error"] == 0.0004143 and doc["units"]["rms_error"] == "m"
    assert doc["summary"]["closed"]["rms_error_gel_mm"] == 0.121 and doc["summary"]["rms_ratio"] == 26.47
    text = summary_text(m)
    assert "line: LqrUnit, 60 s, tracker seed 7" in text
    assert "RMS 0.41 mm (cross-track 0.30 mm, depth 0.28 mm), max 1.52 mm, settling 12.3 s" in text
    assert "in the gel 0.12 mm RMS" in text and "open/closed RMS ratio: 26.5x (in the gel 102.5x)" in text


def test_linearisation_in_the_gel():
    """linearise() in the gel (the robot wholly in it): the heading dynamics and the cross-track
    rate per heading angle are several times slower than in the oil, as the steady speeds are
    (5.0x slower in the gel at 2 Hz, helixplant.gel)."""
    from helixcosim.control.factories import cached_model, speed_ratio
    from helixcosim.units.plant.helixplant import PlantParams
    from helixcosim.units.plant.helixplant.gel import gel_speed_ratio
    oil, gel = cached_model(5.0, 2.0, 0.082), cached_model(5.0, 2.0, 0.082, 4.39, 950.0)
    slow = [np.abs(np.linalg.eigvals(np.asarray(G.A)[2:4, 2:4])).max() for G in (oil, gel)]
    assert 3.0 < slow[0] / slow[1] < 12.0, slow
    r = speed_ratio(oil, gel)
    v = gel_speed_ratio(PlantParams(eta1=5.0, eta_gel=4.39, E_gel=950.0), 2.0, 0.082)
    assert 1.0 / v["ratio"] == pytest.approx(5.0, rel=0.05)
    assert r == pytest.approx(1.0 / v["ratio"], rel=0.35), (r, v)


def test_projection_from_the_last_piece_stays_on_it():
    """Searched from the last piece on (one candidate), the nearest point stays on that piece even
    where an earlier piece is nearer (monotone progress); searched anew, the earlier piece wins."""
    path = make_path(2, radius=0.01, sweep=1.0, x_start=0.0)
    end = project(path, 0.05, 0.05)
    assert end.piece == 2
    back = project(path, -0.02, 0.0, end)
    assert back.piece == 2 and back.clamped and back.foot == path.pieces[2].p0
    assert project(path, -0.02, 0.0).piece == 0
