"""Known-answer tests of helixcosim.analysis on synthetic signals, and figure smoke tests."""
from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest

from helixcosim import analysis as an

TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------
# synthetic runs
# ---------------------------------------------------------------------------
def crossing_run(prefix: str = "plant", v1: float = 2e-3, v2: float = 1e-3, vt: float = 1.5e-3,
                 t_contact: float = 5.0, t_full: float = 8.0, t_end: float = 20.0, dt: float = 0.01,
                 wobble: float = 0.0, f: float = 3.0) -> dict[str, np.ndarray]:
    """A robot at v1 in medium 1, vt while crossing (t_contact..t_full), v2 in medium 2.

    The tail fraction ramps linearly from 0 to 1 over the crossing; the head changes
    medium halfway through it.  The robot spins in sync with a field turning at f.
    """
    n = int(round(t_end / dt)) + 1
    t = np.arange(n) * dt
    x = np.where(t <= t_contact, v1 * t,
                 np.where(t <= t_full, v1 * t_contact + vt * (t - t_contact),
                          v1 * t_contact + vt * (t_full - t_contact) + v2 * (t - t_full)))
    w = TWO_PI * f
    tf = np.clip((t - t_contact) / (t_full - t_contact), 0.0, 1.0)
    head = np.where(t >= 0.5 * (t_contact + t_full), 2.0, 1.0)
    y = wobble * np.sin(w * t)
    z = wobble * np.cos(w * t)
    rate = -w * (1.0 + 0.5 * np.cos(2 * w * t))          # non-uniform, as in the radial position
    c = {"time": t}
    c.update({f"{prefix}.{k}": v for k, v in {
        "x": x, "y": y, "z": z, "alpha": w * t, "beta": 0 * t, "gamma": 0 * t,
        "vx": np.gradient(x, t), "vy": np.gradient(y, t), "vz": np.gradient(z, t),
        "wx": rate.copy(), "wy": 0 * t, "wz": 0 * t, "spin_rate": rate.copy(),
        "field_rate_x": rate, "field_rate_y": 0 * t, "field_rate_z": 0 * t,
        "Bx": 0 * t, "By": 4.48e-3 * np.cos(w * t), "Bz": 4.48e-3 * np.sin(w * t),
        "tail_fraction": tf, "head_medium": head}.items()})
    return c


@pytest.fixture()
def run() -> dict[str, np.ndarray]:
    return crossing_run()


# ---------------------------------------------------------------------------
# 1. mean speed per medium
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("prefix", ["plant", "robot"])
@pytest.mark.parametrize("wobble", [0.0, 0.4e-3])
def test_speed_per_medium_recovers_piecewise_speeds(prefix, wobble):
    cols = crossing_run(prefix=prefix, wobble=wobble)
    res = an.mean_speed_per_medium(cols, prefix=prefix)
    m1, m2 = res["medium1"], res["medium2"]
    assert m1["speed_x"] == pytest.approx(2e-3, rel=1e-9)
    assert m2["speed_x"] == pytest.approx(1e-3, rel=1e-9)
    assert res["speed_ratio"] == pytest.approx(0.5, rel=1e-9)
    # the phases: after t_skip until contact, and after the full crossing to the end
    assert m1["t_start"] == pytest.approx(0.5) and m1["t_end"] == pytest.approx(5.0)
    assert m2["t_start"] == pytest.approx(8.0, abs=0.01) and m2["t_end"] == pytest.approx(20.0)
    assert res["t_contact"] == pytest.approx(5.0, abs=0.01 + 1e-12)
    assert res["t_crossed"] == pytest.approx(8.0, abs=0.01 + 1e-12)
    if wobble == 0.0:
        assert m1["speed_3d"] == pytest.approx(2e-3, rel=1e-9)
        assert m2["path_speed"] == pytest.approx(1e-3, rel=1e-9)
        assert m1["speed_max"] == pytest.approx(2e-3, rel=1e-9)
    else:
        assert m1["path_speed"] > m1["speed_3d"]       # the wobble lengthens the path


def test_speed_medium_never_visited_is_none(run):
    run["plant.tail_fraction"][:] = 0.0
    run["plant.head_medium"][:] = 1
    res = an.mean_speed_per_medium(run)
    assert res["medium2"] is None and res["t_contact"] is None and res["t_crossed"] is None
    assert res["speed_ratio"] is None
    assert res["medium1"]["speed_x"] == pytest.approx(np.ptp(run["plant.x"][50:]) / 19.5, rel=1e-12)


def test_speed_takes_longest_phase_when_head_flickers(run):
    # the head sits on the interface for a while after the first full crossing
    t = run["time"]
    run["plant.head_medium"][(t > 8.2) & (t < 8.4)] = 1
    res = an.mean_speed_per_medium(run)
    assert res["t_crossed"] == pytest.approx(8.0, abs=0.011)
    assert res["medium2"]["t_start"] == pytest.approx(8.4, abs=0.011)
    assert res["medium2"]["speed_x"] == pytest.approx(1e-3, rel=1e-9)


def test_smoothed_velocity_of_uniform_motion_is_exact():
    t = np.arange(0, 5.0, 0.01)
    pos = np.column_stack([3e-3 * t, -1e-3 * t, 0 * t])
    v = an.smoothed_velocity(t, pos, window=0.5)
    np.testing.assert_allclose(v, np.tile([3e-3, -1e-3, 0.0], (t.size, 1)), rtol=1e-9, atol=1e-15)


# ---------------------------------------------------------------------------
# 2. Eq. 12
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("phi", [0.0, 0.3, math.pi / 2, math.pi])
def test_rmse_of_shifted_sine_closed_form(phi):
    # after t_skip = 0.5 s exactly 20 periods of 2 Hz remain: mean(sin^2) = 1/2
    dt, A, w = 1e-3, 7.0, TWO_PI * 2.0
    t = np.arange(10500) * dt
    cols = {"time": t, "plant.wx": A * np.sin(w * t), "plant.field_rate_x": A * np.sin(w * t + phi)}
    expected = A * math.sqrt(2.0) * abs(math.sin(phi / 2))
    assert an.rotation_rmse(cols) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_rmse_axis_and_window(run):
    run["plant.wy"] = run["plant.field_rate_y"] + 2.0
    assert an.rotation_rmse(run, axis="y") == pytest.approx(2.0, rel=1e-12)
    assert an.rotation_rmse(run, axis=1, window=(1.0, 2.0)) == pytest.approx(2.0, rel=1e-12)
    with pytest.raises(ValueError, match="axis"):
        an.rotation_rmse(run, axis=3)
    with pytest.raises(ValueError, match="window"):
        an.rotation_rmse(run, window=(30.0, 40.0))


def test_rmse_per_medium(run):
    m = an.medium_masks(run)
    run["plant.wx"] = run["plant.field_rate_x"] - np.where(m["medium1"], 1.0, np.where(m["medium2"], 3.0, 2.0))
    res = an.rotation_rmse_per_medium(run)
    assert res["medium1"] == pytest.approx(1.0, rel=1e-12)
    assert res["medium2"] == pytest.approx(3.0, rel=1e-12)
    assert res["transition"] == pytest.approx(2.0, rel=1e-12)
    after = run["time"] >= 0.5
    err2 = (run["plant.field_rate_x"] - run["plant.wx"])[after] ** 2
    assert res["all"] == pytest.approx(math.sqrt(err2.mean()), rel=1e-12)


# ---------------------------------------------------------------------------
# 3. spectra
# ---------------------------------------------------------------------------
def rates_run(robot_extra: float = 3.0, c: float = 0.8, fs: float = 200.0, t_end: float = 10.5):
    t = np.arange(int(round(t_end * fs))) / fs
    mean = TWO_PI * 5.0
    field = mean + 10.0 * np.sin(TWO_PI * 5.0 * t)
    robot = mean + c * 10.0 * np.sin(TWO_PI * 5.0 * t) + robot_extra * np.sin(TWO_PI * 2.7 * t + 0.4)
    return {"time": t, "plant.wx": robot, "plant.field_rate_x": field}


def test_spectral_peaks_finds_drive_and_slip_peaks():
    sp = an.spectral_peaks(rates_run())
    df = sp["df"]
    assert df == pytest.approx(0.1, rel=1e-9)                 # 10 s window at 200 Hz
    assert sp["n"] == 2000 and sp["t0"] == pytest.approx(0.5)
    assert sp["peak_field"] == pytest.approx(5.0, abs=df)
    assert sp["peak_robot"] == pytest.approx(5.0, abs=df)
    secondary = [p["freq"] for p in sp["peaks_robot"][1:]]
    assert any(abs(f - 2.7) <= df for f in secondary)
    assert sp["mean_field"] == pytest.approx(TWO_PI * 5.0, rel=1e-9)
    assert sp["freqs"].shape == sp["psd_robot"].shape == sp["psd_field"].shape


@pytest.mark.parametrize("c", [1.0, 0.9, 0.5])
def test_spectral_relative_difference_of_scaled_signal(c):
    sp = an.spectral_peaks(rates_run(robot_extra=0.0, c=c))
    assert sp["rel_diff_l1"] == pytest.approx(abs(c * c - 1.0), abs=1e-9)
    assert sp["peak_reduction"] == pytest.approx(1.0 - c * c, abs=1e-9)


def test_spectral_welch_and_window():
    sp = an.spectral_peaks(rates_run(), window=(0.5, 8.5), method="welch", nperseg=800)
    assert sp["df"] == pytest.approx(0.25, rel=1e-9)
    assert sp["peak_robot"] == pytest.approx(5.0, abs=sp["df"])
    assert sp["t1"] <= 8.5


def test_spectral_needs_uniform_time():
    cols = rates_run()
    cols["time"] = cols["time"] + 1e-3 * cols["time"] ** 2
    with pytest.raises(ValueError, match="uniformly"):
        an.spectral_peaks(cols)


def test_find_spectral_peaks_order_and_threshold():
    f = np.arange(0, 10.01, 0.1)
    psd = 5.0 * np.exp(-((f - 3.0) / 0.2) ** 2) + 1.0 * np.exp(-((f - 7.0) / 0.2) ** 2)
    peaks = an.find_spectral_peaks(f, psd, min_rel_height=0.1)
    assert [round(p["freq"], 6) for p in peaks] == [3.0, 7.0]
    assert peaks[1]["rel_height"] == pytest.approx(0.2, rel=1e-6)
    assert len(an.find_spectral_peaks(f, psd, min_rel_height=0.5)) == 1


# ---------------------------------------------------------------------------
# 4. wobble
# ---------------------------------------------------------------------------
def wobble_cols(a: float, b: float, cy: float, cz: float, f: float = 1.0):
    # 20 s, 100 samples per period; the window's centre (10 s) is a peak of cos,
    # so the wobble is orthogonal to the fitted line and both extremes are sampled
    t = np.arange(2001) * 0.01
    w = TWO_PI * f
    return {"time": t, "plant.x": 1e-3 * t, "plant.y": a * np.cos(w * t) + cy * t + 1e-3,
            "plant.z": b * np.cos(w * t) + cz * t}


@pytest.mark.parametrize("cy, cz", [(0.0, 0.0), (2e-4, -5e-5)])
def test_wobble_amplitude_about_drift(cy, cz):
    a, b = 0.6e-3, 0.25e-3
    res = an.wobble_amplitude(wobble_cols(a, b, cy, cz), t_skip=0.0)
    assert res["amp_y"] == pytest.approx(a, rel=1e-9)
    assert res["amp_z"] == pytest.approx(b, rel=1e-9)
    assert res["drift_y"] == pytest.approx(cy, abs=1e-15)
    assert res["drift_z"] == pytest.approx(cz, abs=1e-15)
    assert res["rms_y"] == pytest.approx(a / math.sqrt(2), rel=1e-3)
    if cy == cz == 0.0:
        assert res["dy_box"] == pytest.approx(2 * a, rel=1e-12)
        assert res["box_area"] == pytest.approx(4 * a * b, rel=1e-12)
    else:
        assert res["dy_box"] > 2 * a                          # the box includes the drift


def test_wobble_per_medium():
    cols = wobble_cols(1.0, 1.0, 0.0, 0.0)
    t = cols["time"]
    amp = np.where(t < 10.0, 0.8e-3, 0.2e-3)
    cos = np.cos(TWO_PI * t)
    cols["plant.y"] = amp * cos
    cols["plant.z"] = 0.5 * amp * cos
    cols["plant.tail_fraction"] = (t >= 10.0).astype(float)
    res = an.wobble_amplitude(cols, t_skip=0.0, per_medium=True)
    assert res["medium1"]["amp_y"] == pytest.approx(0.8e-3, rel=1e-2)
    assert res["medium2"]["amp_y"] == pytest.approx(0.2e-3, rel=1e-2)
    assert res["medium2"]["amp_z"] == pytest.approx(0.1e-3, rel=1e-2)
    assert res["medium2"]["t0"] == pytest.approx(10.0)


# ---------------------------------------------------------------------------
# 5. step-out
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("factor, out_of_sync", [(1.0, False), (0.5, True), (0.97, False), (0.9, True)])
def test_step_out_ratio(run, factor, out_of_sync):
    run["plant.spin_rate"] = factor * run["plant.field_rate_x"]
    res = an.step_out(run)
    assert res["all"]["ratio"] == pytest.approx(factor, rel=1e-9)
    assert res["all"]["step_out"] is out_of_sync
    assert res["step_out"] is out_of_sync
    w = TWO_PI * 3.0
    assert res["all"]["field_rate"] == pytest.approx(w, rel=1e-3)
    assert res["all"]["slip_frequency"] == pytest.approx((1 - factor) * res["all"]["field_rate"] / TWO_PI,
                                                         rel=1e-9, abs=1e-12)


def test_step_out_per_medium(run):
    m2 = an.medium_masks(run)["medium2"]
    run["plant.spin_rate"] = np.where(m2, 0.5, 1.0) * run["plant.field_rate_x"]
    res = an.step_out(run)
    assert res["medium1"]["step_out"] is False
    assert res["medium1"]["ratio"] == pytest.approx(1.0, rel=1e-9)
    assert res["medium2"]["step_out"] is True
    assert res["medium2"]["ratio"] == pytest.approx(0.5, rel=1e-9)
    assert res["step_out"] is True


def test_large_rmse_in_sync_is_not_step_out(run):
    # the field's rate swings 0.5x..1.5x its mean; a robot turning at the mean rate is in sync
    run["plant.wx"] = np.full_like(run["time"], np.mean(run["plant.field_rate_x"]))
    run["plant.spin_rate"] = run["plant.wx"]
    w = TWO_PI * 3.0
    assert an.rotation_rmse(run) == pytest.approx(0.5 * w / math.sqrt(2), rel=1e-3)
    assert an.step_out(run)["step_out"] is False


# ---------------------------------------------------------------------------
# 7. Eq. 19
# ---------------------------------------------------------------------------
def test_normalised_sensitivity():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(50, 6, 3)) * np.array([1e-3, 10.0, 1.0])
    S[:, 2, 1] = 0.0
    S_hat = an.normalised_sensitivity(S)
    assert S_hat.shape == S.shape and np.all(np.isfinite(S_hat))
    peak = np.max(np.abs(S_hat), axis=0)
    expected = np.ones((6, 3))
    expected[2, 1] = 0.0
    np.testing.assert_allclose(peak, expected, rtol=1e-15)
    np.testing.assert_array_equal(S_hat[:, 2, 1], 0.0)
    np.testing.assert_allclose(S_hat * np.max(np.abs(S), axis=0), S, rtol=1e-14)
    np.testing.assert_allclose(an.normalised_sensitivity(np.array([0.0, -4.0, 2.0])), [0.0, -1.0, 0.5])
    with pytest.raises(ValueError, match="non-finite"):
        an.normalised_sensitivity(np.array([1.0, np.nan]))


# ---------------------------------------------------------------------------
# 6. summary
# ---------------------------------------------------------------------------
def test_summary_is_json_serialisable(run):
    s = an.summary(run)
    text = json.dumps(s, allow_nan=False)
    back = json.loads(text)
    assert back["speed"]["medium1"]["speed_x"] == pytest.approx(2e-3, rel=1e-9)
    assert back["step_out"]["step_out"] is False
    assert back["unavailable"] == {}
    for key in ("speed", "rmse", "spectrum", "wobble", "step_out"):
        assert back[key] is not None
    assert "freqs" not in back["spectrum"]


def test_summary_without_medium_two_and_with_nan(run):
    run["plant.tail_fraction"][:] = 0.0
    run["plant.head_medium"][:] = 1
    run["plant.wx"][1000] = np.nan                    # a NaN in the data must not leak into the JSON
    s = an.summary(run)
    json.dumps(s, allow_nan=False)
    assert s["speed"]["medium2"] is None and s["step_out"]["medium2"] is None
    assert s["rmse"]["all"] is None                 # NaN -> None


def test_summary_lists_unavailable_sections(run):
    del run["plant.field_rate_x"]
    s = an.summary(run)
    json.dumps(s, allow_nan=False)
    assert s["rmse"] is None and "plant.field_rate_x" in s["unavailable"]["rmse"]
    assert s["speed"] is not None
    with pytest.raises(ValueError, match="plant.field_rate_x"):
        an.summary(run, strict=True)


def test_jsonable_converts_numpy_types():
    obj = {"a": np.float64(1.5), "b": np.int64(2), "c": np.array([1.0, np.inf]), "d": (np.bool_(True),)}
    from helixcosim.cosim.fileio import jsonable
    assert jsonable(obj) == {"a": 1.5, "b": 2, "c": [1.0, None], "d": [True]}


# ---------------------------------------------------------------------------
# missing columns
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("func, missing", [
    (an.mean_speed_per_medium, "plant.tail_fraction"),
    (an.mean_speed_per_medium, "plant.y"),
    (an.rotation_rmse, "plant.wx"),
    (an.rotation_rmse, "plant.field_rate_x"),
    (an.rotation_rmse_per_medium, "plant.tail_fraction"),
    (an.spectral_peaks, "plant.field_rate_x"),
    (an.wobble_amplitude, "plant.z"),
    (an.step_out, "plant.spin_rate"),
    (an.step_out, "plant.field_rate_z"),
    (an.summary, "time"),
])
def test_missing_column_raises_naming_it(run, func, missing):
    del run[missing]
    with pytest.raises(ValueError, match=f"'{missing}'"):
        func(run)


def test_wrong_length_column_raises(run):
    run["plant.x"] = run["plant.x"][:-1]
    with pytest.raises(ValueError, match="plant.x"):
        an.mean_speed_per_medium(run)


# ---------------------------------------------------------------------------
# figures (smoke)
# ---------------------------------------------------------------------------
def png_size(path: Path) -> tuple[int, int]:
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def _fig_calls():
    from helixcosim.paper import figures as fg

    short = crossing_run(t_end=10.0, dt=0.02, wobble=0.3e-3, t_contact=3.0, t_full=6.0)
    n = short["time"].size
    states = np.column_stack([short[f"plant.{k}"] for k in ("x", "y", "z", "alpha", "beta", "gamma")])
    S_hat = an.normalised_sensitivity(np.sin(np.outer(short["time"], np.arange(1, 13))).reshape(n, 6, 2))
    grid = [{"f": f, "p": p, "eta_ratio": e, "rmse": f * p * 100 * e}
            for f in (3, 5, 7, 10) for p in (0.075, 0.080) for e in (1.3, 1.8)]
    return {
        "fig2": lambda out, fs: fg.fig2_trajectory(short, out, interface_x=0.008, figsize=fs),
        "fig3": lambda out, fs: fg.fig3_rates({"f = 3 Hz": short, "f = 3 Hz again": short}, out, figsize=fs),
        "fig4": lambda out, fs: fg.fig4_rmse_grid(grid, out, figsize=fs),
        "fig5": lambda out, fs: fg.fig5_sensitivities(short["time"], states, S_hat, ["f", "p"], out, figsize=fs),
        "fig78": lambda out, fs: fg.fig78_experiment(short, out, interface_x=0.008, figsize=fs),
    }


@pytest.mark.parametrize("name", ["fig2", "fig3", "fig4", "fig5", "fig78"])
def test_figure_smoke(tmp_path, name):
    out = tmp_path / "figs" / f"{name}.png"
    path = _fig_calls()[name](out, (6.4, 4.8))
    assert Path(path) == out and out.is_file() and out.stat().st_size > 1000
    assert png_size(out) == (960, 720)                 # 6.4 x 4.8 in at 150 dpi
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]   # no temporary left behind


def test_figure_rejects_bad_input(tmp_path):
    from helixcosim.paper import figures as fg

    with pytest.raises(ValueError, match="grid\\[0\\] has no key 'rmse'"):
        fg.fig4_rmse_grid([{"f": 3, "p": 0.075, "eta_ratio": 1.3}], tmp_path / "x.png")
    with pytest.raises(ValueError, match="S_hat must have shape"):
        fg.fig5_sensitivities(np.arange(3.0), np.zeros((3, 6)), np.zeros((3, 6, 1)), ["f", "p"],
                              tmp_path / "y.png")
    assert list(tmp_path.iterdir()) == []
