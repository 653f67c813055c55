"""Physics of the helix plant against known answers (issue 2, tests 1-7).

Closed forms: Purcell's A, B, D (slender-body resistive-force theory of a helix); force-free swimming speed; Adler's
step-out law; magpylib's exact field of the 35 x 20 mm magnet; finite
differences for every derivative.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from helixcosim.units.plant.helixplant import (PLANT_PARAMS, HelixGeometry, PlantModel, PlantParams, axial_magnet,
                        discretise, local_coefficients, purcell_abd, radial_magnet, simulate)
from helixcosim.units.plant.helixplant.drag import head_matrices, segment_matrices
from helixcosim.units.plant.helixplant.magnet import K_MU, field, field_and_jacobians, force
from helixcosim.units.plant.helixplant.model import NZ, EulerSingularityError

PAPER = HelixGeometry()
M_ACT = 18.89


def geometric_origin(disc):
    """The helix start on the axis, in CoM coordinates (Purcell's reference point is on the axis)."""
    return -disc.com_geometric


# ---------------------------------------------------------------- 1. Purcell
@pytest.mark.parametrize("geom", [
    replace(PAPER, length=4 * PAPER.pitch),                                     # paper's helix, 4 turns
    HelixGeometry(length=15e-3, pitch=5e-3, helix_radius=1e-3, filament_radius=0.1e-3),
    HelixGeometry(length=20e-3, pitch=2e-3, helix_radius=0.4e-3, filament_radius=0.03e-3,
                  handedness=-1),
], ids=["paper-4turns", "wide-3turns", "left-10turns"])
@pytest.mark.parametrize("model", ["lighthill", "gray_hancock"])
def test_tail_matches_purcell_closed_form(geom, model):
    ct, cn = local_coefficients(geom, model, eta=5.0)
    A, B, D = purcell_abd(geom, ct, cn)
    disc = discretise(geom, int(round(24 * geom.turns)))
    Mt = segment_matrices(disc, ct, cn, origin=geometric_origin(disc)).sum(axis=0)
    assert Mt[0, 0] == pytest.approx(A, rel=1e-10)
    assert abs(Mt[0, 3]) == pytest.approx(B, rel=1e-10)
    assert Mt[3, 3] == pytest.approx(D, rel=1e-10)
    # the coupling changes sign with the handedness
    mirrored = discretise(replace(geom, handedness=-geom.handedness), disc.s.size)
    Mm = segment_matrices(mirrored, ct, cn, origin=geometric_origin(mirrored)).sum(axis=0)
    assert Mm[0, 3] == pytest.approx(-Mt[0, 3], rel=1e-12)
    # the full matrix is symmetric positive definite
    Mfull = Mt + head_matrices(disc, geom.head_radius) * 5.0
    assert np.allclose(Mfull, Mfull.T, rtol=0, atol=1e-12 * np.abs(Mfull).max())
    assert np.all(np.linalg.eigvalsh(Mfull) > 0)


def test_paper_coefficients_match_the_closed_forms():
    """Lighthill's and Gray-Hancock's coefficients of the paper's helix at 5 Pa s: Lighthill
    C_t = 11.76, C_n = 19.82; Gray-Hancock 7.65, 12.31 N s/m^2."""
    assert local_coefficients(PAPER, "lighthill", 5.0) == pytest.approx((11.76, 19.82), abs=0.006)
    assert local_coefficients(PAPER, "gray_hancock", 5.0) == pytest.approx((7.65, 12.31), abs=0.006)
    assert np.degrees(PAPER.pitch_angle) == pytest.approx(51.5, abs=0.05)
    assert PAPER.contour_length == pytest.approx(18.8e-3, rel=2e-3)


def test_discretisation_converges_for_fractional_turns():
    """3.9 turns (the paper's helix): midpoint rule converges at second order in N."""
    ct, cn = local_coefficients(PAPER, "lighthill", 1.0)

    def tail(n):
        d = discretise(PAPER, n)
        return segment_matrices(d, ct, cn, origin=geometric_origin(d)).sum(axis=0)

    ref = tail(12800)
    errs = [np.abs(tail(n) - ref).max() / np.abs(ref).max() for n in (50, 100, 200, 400)]
    assert errs[-1] < 1e-4
    for coarse, fine in zip(errs, errs[1:]):
        assert coarse / fine > 3.5  # second order: ratio 4 per doubling


# ------------------------------------------------ 2. force-free swimming speed
def swimmer(turns: float, eta: float, **kw) -> PlantParams:
    geom = replace(PAPER, length=turns * PAPER.pitch)
    return PlantParams(geometry=geom, n_segments=int(24 * turns), eta1=eta, eta2=eta,
                       magnetic_force=False, gravity=False, position_mode=1,
                       interface_point=(1.0, 0.0, 0.0), **kw)


def mean_over_periods(res, f, n_skip_periods=1):
    t, x = res["t"], res["x"]
    T = 1.0 / f
    i0 = np.searchsorted(t, n_skip_periods * T - 1e-12)
    n_per = int((t[-1] - t[i0]) / T + 1e-9)
    i1 = np.searchsorted(t, t[i0] + n_per * T - 1e-12)
    return (x[i1] - x[i0]) / (t[i1] - t[i0])


def force_free_prediction(model: PlantModel, omega: float) -> float:
    """Axial speed of the force-free robot rotating at ω about its axis, from the full 6x6 matrix:
    zero force and zero transverse torque, ω_x prescribed."""
    p = model.params
    M = model.W_tail + model.W_head
    M = M * p.eta1
    free = [0, 1, 2, 4, 5]
    # M[free, free] v_free + M[free, 3] ω = 0
    v = np.linalg.solve(M[np.ix_(free, free)], -M[free, 3] * omega)
    return float(v[0])


@pytest.mark.parametrize("eta", [2.0, 5.0])
def test_free_swimming_speed_below_step_out(eta):
    f = 0.2 * 5.0 / eta  # well below step-out at both viscosities
    params = swimmer(10, eta, max_step=0.01)
    model = PlantModel(params)
    mag = axial_magnet(f, 0.075, M_ACT, offset_mode=True)
    res = simulate(model, np.zeros(6), mag, t_end=4.0 / f, h=0.05)
    v = mean_over_periods(res, f)
    omega = 2 * np.pi * f
    geom = params.geometry
    ct, cn = local_coefficients(geom, "lighthill", eta)
    A, B, _ = purcell_abd(geom, ct, cn)
    A0 = 6 * np.pi * eta * geom.head_radius
    v_closed = B * omega / (A + A0)
    assert abs(v[0]) == pytest.approx(v_closed, rel=0.01)
    assert abs(v[0]) == pytest.approx(abs(force_free_prediction(model, omega)), rel=3e-3)
    # the speed per revolution does not depend on the viscosity scale: a run at 1 Pa s and the
    # same f / eta swims the same distance per turn (the closed form's A, B and A0 all scale with eta)
    ref = PlantModel(swimmer(10, 1.0, max_step=0.01))
    f1 = 0.2 * 5.0 / 1.0
    v1 = mean_over_periods(simulate(ref, np.zeros(6), axial_magnet(f1, 0.075, M_ACT, offset_mode=True),
                                    t_end=4.0 / f1, h=0.05), f1)
    assert abs(v[0]) / f == pytest.approx(abs(v1[0]) / f1, rel=2e-3)


def test_swimming_speed_independent_of_viscosity():
    f = 0.4
    speeds = []
    for eta in (1.0, 3.0):
        model = PlantModel(swimmer(10, eta, max_step=0.01))
        res = simulate(model, np.zeros(6), axial_magnet(f, 0.075, M_ACT, offset_mode=True),
                       t_end=4.0 / f, h=0.05)
        speeds.append(mean_over_periods(res, f)[0])
    assert speeds[0] == pytest.approx(speeds[1], rel=2e-3)


# ------------------------------------------------------------- 3. Adler
def d_eff_full(model: PlantModel) -> float:
    """Effective rotational resistance about the axis, force- and transverse-torque-free."""
    M = (model.W_tail + model.W_head) * model.params.eta1
    return 1.0 / np.linalg.inv(M)[3, 3]


@pytest.mark.parametrize("ratio", [1.3, 2.0])
def test_mean_rotation_rate_follows_adler_above_step_out(ratio):
    params = PlantParams(n_segments=96, eta1=5.0, eta2=5.0, magnetic_force=False, gravity=False,
                         position_mode=1, interface_point=(1.0, 0.0, 0.0), max_step=5e-4)
    model = PlantModel(params)
    p_mag = 0.075
    # the field acts on the head, which sits |head_x| closer to the magnet than the CoM
    Bmag = K_MU * M_ACT / (p_mag + model.head[0]) ** 3
    w_so = params.m_head * Bmag / d_eff_full(model)
    w = ratio * w_so
    mag = axial_magnet(w / (2 * np.pi), p_mag, M_ACT, offset_mode=True)
    w_slip = np.sqrt(w**2 - w_so**2)
    n_slip = 8
    t_end = round((n_slip + 1.5) * 2 * np.pi / w_slip, 2)
    res = simulate(model, np.zeros(6), mag, t_end=t_end, h=0.005)
    # lag of the robot behind the field; the robot's roll angle is alpha (small wobble)
    lag = w * res["t"] - res["x"][:, 3]
    k = np.floor(lag / (2 * np.pi))
    slips = np.nonzero(np.diff(k) > 0)[0]
    assert len(slips) >= n_slip
    t0, t1 = res["t"][slips[0]], res["t"][slips[-1]]
    a0, a1 = res["x"][slips[0], 3], res["x"][slips[-1], 3]
    mean_rate = (a1 - a0) / (t1 - t0)
    adler = w - np.sqrt(w**2 - w_so**2)
    # measured 2.7e-4 (ratio 1.3) and 6e-5 (2.0): the robot's small wobble and the slip
    # instants read off a 5 ms grid are what is left
    assert mean_rate == pytest.approx(adler, rel=1e-3)


def test_synchronous_below_step_out():
    params = PlantParams(eta1=5.0, eta2=5.0, magnetic_force=False, gravity=False, position_mode=1,
                         interface_point=(1.0, 0.0, 0.0))
    model = PlantModel(params)
    w_so = params.m_head * K_MU * M_ACT / 0.075**3 / d_eff_full(model)
    f = 0.7 * w_so / (2 * np.pi)
    res = simulate(model, np.zeros(6), axial_magnet(f, 0.075, M_ACT, offset_mode=True), 2.0, 0.01)
    tail = res["t"] > 1.0
    rate = np.polyfit(res["t"][tail], res["x"][tail, 3], 1)[0]
    assert rate == pytest.approx(2 * np.pi * f, rel=1e-3)


# ------------------------------------------------- 4. field against magpylib
# magpylib is a declared test dependency: imported where it is used, so that if it is missing
# these tests fail (not skip) and the other physics tests still run


def _magpylib():
    import magpylib
    return magpylib


def magpy_cylinder():
    V = np.pi * 0.0175**2 * 0.02
    J = M_ACT * 4e-7 * np.pi / V  # polarisation [T] giving the 18.89 A m^2 moment
    return _magpylib().magnet.Cylinder(polarization=(0, 0, J), dimension=(0.035, 0.02))


@pytest.mark.parametrize("r", [0.075, 0.080, 0.085])
@pytest.mark.parametrize("direction", [(0, 0, 1), (1, 0, 0), (1, 0, 1), (0.3, -0.5, 0.8)])
def test_dipole_field_against_magpylib(r, direction):
    mag = magpy_cylinder()
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    p = r * u
    M = np.array([0.0, 0.0, M_ACT])
    B_exact = mag.getB(p)
    B_dip = field(p, M)
    assert np.linalg.norm(B_dip - B_exact) / np.linalg.norm(B_exact) < 0.05
    # gradient: central differences of the exact field against the analytic dipole gradient
    h = 1e-5
    G_exact = np.array([(mag.getB(p + h * e) - mag.getB(p - h * e)) / (2 * h) for e in np.eye(3)]).T
    _, G_dip, _ = field_and_jacobians(p, M)
    assert np.linalg.norm(G_dip - G_exact) / np.linalg.norm(G_exact) < 0.085


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_force_is_gradient_of_energy(seed):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=3)
    p *= 0.08 / np.linalg.norm(p)
    M = rng.normal(size=3) * 10
    m = rng.normal(size=3) * 6e-4
    h = 1e-7
    grad = np.array([(m @ field(p + h * e, M) - m @ field(p - h * e, M)) / (2 * h) for e in np.eye(3)])
    assert np.allclose(force(p, M, m), grad, rtol=1e-6, atol=1e-9 * np.abs(grad).max())


def test_field_magnitude_at_75mm_matches_the_dipole_formula():
    """The dipole field of the 18.89 A m^2 magnet 75 mm away, at right angles to its moment: 4.48 mT."""
    assert K_MU * M_ACT / 0.075**3 == pytest.approx(4.48e-3, rel=1e-3)


# ------------------------------------------------ 5. exact Jacobians of g
CASES = {
    "interface": (PlantParams(interface_point=(0.005, 0, 0)),
                  [0.0, 1e-3, -5e-4, 0.3, 0.2, -0.1], [0.0, 0.0, 0.075], 0),
    "gel-oblique": (PlantParams(medium2_model="gel", interface_point=(0.004, 0, 0),
                                interface_normal=(1, 0.2, 0.1)),
                    [0.0, 1e-3, -5e-4, 0.3, 0.2, -0.1], [0.0, 0.0, 0.075], 0),
    # wholly in the gel: the spin rate's fixed point decides |eta*| (and its Jacobian)
    "gel-inside": (PlantParams(medium2_model="gel", interface_point=(-1.0, 0, 0)),
                   [0.0, 1e-3, -5e-4, 0.3, 0.2, -0.1], [0.0, 0.0, 0.075], 0),
    # a weak magnet far away: the spin rate is below the Kelvin-Voigt floor
    "gel-slow": (PlantParams(medium2_model="gel", interface_point=(-1.0, 0, 0)),
                 [0.0, 1e-3, -5e-4, 0.3, 0.2, -0.1], [0.0, 0.0, 0.33], 0),
    "offset-printed-torque": (PlantParams(position_mode=1, buoyancy_torque_printed=True, rho2=1100,
                                          interface_point=(0.003, 0, 0)),
                              [0.0, 2e-3, 1e-3, 1.0, -0.4, 0.7], [1e-3, 2e-3, 0.075], 1),
    "gray-hancock-left": (PlantParams(drag_model="gray_hancock",
                                      geometry=replace(PAPER, handedness=-1)),
                          [0.047, 0.0, 0.0, -2.0, 0.1, 0.3], [0.03, 0.01, 0.07], 0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_jacobian_against_central_differences(case):
    params, x, pm, mode = CASES[case]
    params = replace(params, position_mode=mode)  # mode 0: the absolute magnet position branch
    x, pm = np.array(x), np.array(pm)
    M = np.array([0.0, 10.0, 15.0])
    Om = np.array([-30.0, 1.0, 2.0])
    g, J, _ = PlantModel(params).rhs(x, pm, M, Om, jac=True)
    z = np.concatenate([x, pm, M, Om, params.theta()])

    def gz(z):
        pr = replace(params, **dict(zip(PLANT_PARAMS, z[15:])))
        return PlantModel(pr).rhs(z[:6], z[6:9], z[9:12], z[12:15])[0]

    Jn = np.empty((6, NZ))
    for k in range(NZ):
        h = 1e-6 * max(abs(z[k]), 1e-3)
        zp, zm = z.copy(), z.copy()
        zp[k] += h
        zm[k] -= h
        Jn[:, k] = (gz(zp) - gz(zm)) / (2 * h)
    scale = np.abs(Jn).max(axis=1, keepdims=True)
    assert np.all(np.abs(J - Jn) <= 1e-6 * scale), np.abs(J - Jn).max(axis=1) / scale[:, 0]


def test_euler_singularity_is_a_clear_error():
    model = PlantModel(PlantParams())
    with pytest.raises(EulerSingularityError, match="beta"):
        model.rhs(np.array([0, 0, 0, 0, np.pi / 2, 0]), np.array([0, 0, 0.075]),
                  np.array([0, 18.89, 0]), np.zeros(3))


def test_magnet_at_robot_is_refused():
    model = PlantModel(PlantParams(position_mode=0))
    with pytest.raises(ValueError, match="magnet"):
        model.rhs(np.zeros(6), model.head.copy(), np.array([0, 18.89, 0]), np.zeros(3))


# -------------------------------- 6. sensitivities against whole-run differences
def run_with(params: PlantParams, f: float, p: float, moment: float, active=(), t_end=0.6):
    model = PlantModel(params)
    mag = radial_magnet(f, p, moment, sense=-1.0, offset_mode=True)
    return simulate(model, np.zeros(6), mag, t_end=t_end, h=0.01, tangents=active)


SENS_CASES = {
    "newtonian": (PlantParams(position_mode=1, interface_point=(0.0, 0, 0), interface_width=2e-3),
                  ("f", "p", "moment", "eta1", "eta2", "m_head")),
    "gel": (PlantParams(position_mode=1, medium2_model="gel",
                        interface_point=(0.0, 0, 0), interface_width=2e-3),
            ("eta_gel", "E_gel", "f", "moment")),
}


@pytest.mark.parametrize("case", list(SENS_CASES))
def test_sensitivities_match_central_differences_of_runs(case):
    params, active = SENS_CASES[case]
    nominal = {"f": 2.0, "p": 0.075, "moment": M_ACT}
    res = run_with(params, **nominal, active=active)
    for j, q in enumerate(active):
        if q in nominal:
            v0 = nominal[q]
            dq = 1e-5 * v0
            plus = run_with(params, **{**nominal, q: v0 + dq})
            minus = run_with(params, **{**nominal, q: v0 - dq})
        else:
            v0 = getattr(params, q)
            dq = 1e-5 * v0
            plus = run_with(replace(params, **{q: v0 + dq}), **nominal)
            minus = run_with(replace(params, **{q: v0 - dq}), **nominal)
        fd = (plus["x"] - minus["x"]) / (2 * dq)
        an = res["T"][:, :, j]
        for i in range(6):
            scale = np.abs(fd[:, i]).max()
            if scale < 1e-12:
                continue
            rel = np.abs(an[:, i] - fd[:, i]).max() / scale
            assert rel <= 1e-7, f"S[{i}, {q}] relative error {rel:.2e}"


# ----------------------------------------------- 7. equal media = one medium
def test_two_media_with_equal_viscosity_give_single_medium_result():
    f, p = 3.0, 0.075
    base = PlantParams(position_mode=1, eta1=5.0, eta2=5.0, rho2=971.0)
    # the head leads (its front 0.84 mm ahead of the CoM): a plane at 0.5 mm is straddled from the start
    crossing = replace(base, interface_point=(0.0005, 0, 0), interface_width=1e-4)
    far = replace(base, interface_point=(10.0, 0, 0))
    a = run_with(crossing, f, p, M_ACT, t_end=1.0)
    b = run_with(far, f, p, M_ACT, t_end=1.0)
    assert np.abs(a["x"] - b["x"]).max() <= 1e-12 * np.abs(b["x"]).max()
    # and a slower second medium does change the result (the check can fail)
    c = run_with(replace(crossing, eta2=10.0), f, p, M_ACT, t_end=1.0)
    assert np.abs(c["x"][:, 0] - b["x"][:, 0]).max() > 1e-5


def test_result_independent_of_communication_step():
    model = PlantModel(PlantParams(position_mode=0))
    mag = radial_magnet(3.0, 0.075, M_ACT, sense=-1.0, offset_mode=False, speed=2e-3)
    # both communication steps are whole multiples of max_step, so the internal grids coincide
    assert model.params.max_step == 0.005
    a = simulate(model, np.zeros(6), mag, t_end=0.4, h=0.005)
    b = simulate(model, np.zeros(6), mag, t_end=0.4, h=0.02)
    assert np.allclose(a["x"][::4], b["x"], rtol=0, atol=1e-12)


def test_rotation_matrix_is_zyx_product():
    from helixcosim.units.plant.helixplant.model import rotation_zyx

    def rx(t):
        return np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])

    def ry(t):
        return np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])

    def rz(t):
        return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]])

    a, b, c = 0.3, -0.7, 1.2
    R, dR = rotation_zyx(a, b, c)
    assert np.allclose(R, rz(c) @ ry(b) @ rx(a), atol=1e-15)
    h = 1e-6
    num = [(rz(c) @ ry(b) @ rx(a + h) - rz(c) @ ry(b) @ rx(a - h)) / (2 * h),
           (rz(c) @ ry(b + h) @ rx(a) - rz(c) @ ry(b - h) @ rx(a)) / (2 * h),
           (rz(c + h) @ ry(b) @ rx(a) - rz(c - h) @ ry(b) @ rx(a)) / (2 * h)]
    assert np.allclose(dR, num, atol=1e-9)


@pytest.mark.parametrize("frame", ["lab", "body"])
def test_resistance_matrix_spd_and_consistent_with_rhs(frame):
    """Symmetric positive definite, and the balance M v = f holds for the velocities g returns."""
    params = PlantParams(interface_point=(0.003, 0, 0), eta2=9.0, gravity=False)
    model = PlantModel(params)
    x = np.array([0.0, 1e-3, -2e-3, 0.4, 0.3, -0.2])
    Mres = model.resistance_matrix(x, frame=frame)
    assert np.allclose(Mres, Mres.T, rtol=0, atol=1e-12 * np.abs(Mres).max())
    assert np.all(np.linalg.eigvalsh(Mres) > 0)
    if frame == "lab":
        pm, M, Om = np.array([0, 0, 0.075]), np.array([0, 10.0, 15.0]), np.zeros(3)
        _, _, info = model.rhs(x, pm, M, Om, aux=True)
        R = info["R"]
        tau = info["tau_m"] + np.cross(R @ model.head, info["F_m"])
        f = Mres @ np.concatenate([info["U"], info["omega"]])
        assert np.allclose(f, np.concatenate([info["F_m"], tau]), rtol=1e-9, atol=1e-18)
        # dissipation U.F + w.tau >= 0
        assert np.concatenate([info["U"], info["omega"]]) @ f > 0


def test_step_out_frequency_by_bisection_matches_the_closed_form():
    """analysis.step_out_frequency, on a uniform rotating field (axial magnet at a fixed offset,
    torque only), against f_so = m B / (2π D_eff) (the torque's maximum over the effective
    rotational resistance about the axis): within 1 %."""
    from helixcosim import analysis as an
    params = PlantParams(n_segments=48, eta1=5.0, eta2=5.0, magnetic_force=False, gravity=False,
                         position_mode=1, interface_point=(1.0, 0.0, 0.0), max_step=1e-3)
    model = PlantModel(params)
    p_mag = 0.075
    Bmag = K_MU * M_ACT / (p_mag + model.head[0]) ** 3
    f_closed = params.m_head * Bmag / d_eff_full(model) / (2 * np.pi)

    def run(f: float) -> dict:
        mag = axial_magnet(f, p_mag, M_ACT, offset_mode=True)
        t_end = round(0.5 + 40.0 / f, 2)  # the transient, then 40 field turns
        res = simulate(model, np.zeros(6), mag, t_end=t_end, h=0.01)
        fr = res["field_rate"]
        return {"time": res["t"], "plant.spin_rate": res["spin_rate"], "plant.field_rate_x": fr[:, 0],
                "plant.field_rate_y": fr[:, 1], "plant.field_rate_z": fr[:, 2]}

    found = an.step_out_frequency(run, 0.8 * f_closed, 1.25 * f_closed, rel_tol=2e-3)
    assert found["f_step_out"] == pytest.approx(f_closed, rel=0.01)
    assert found["rel_width"] <= 2e-3 and found["runs"] <= 40
    assert any(not tr["in_sync"] and tr["slip_cycles"] >= 1 for tr in found["trials"])
    with pytest.raises(ValueError, match="f_slip .* is in sync"):
        an.step_out_frequency(run, 0.5 * f_closed, 0.7 * f_closed)


def test_default_robot_swims_head_first():
    """The paper's robot: its magnetic head leads.  With the default geometry (head one head
    radius beyond the tail's end) and a field turning about +x, the robot swims along +x and its
    head is ahead of the tail's free end all the way."""
    geom = HelixGeometry()
    assert geom.head_position == pytest.approx(geom.length + geom.head_radius)
    model = PlantModel(PlantParams(eta1=5.0, eta2=5.0))
    res = simulate(model, np.zeros(6), radial_magnet(3.0, 0.075, M_ACT, sense=-1.0, offset_mode=True),
                   t_end=3.0, h=0.01)
    x = res["x"]
    assert x[-1, 0] - x[50, 0] > 1e-3  # swims along +x: > 1 mm in 2.5 s
    tail_end = model.points[np.argmin(model.points[:, 0])]  # the tail's free end, body frame
    for k in range(50, len(x), 25):
        from helixcosim.units.plant.helixplant.model import rotation_zyx
        R, _ = rotation_zyx(*x[k, 3:6], derivatives=False)
        head_x = x[k, 0] + (R @ model.head)[0]
        tail_x = x[k, 0] + (R @ tail_end)[0]
        assert head_x - tail_x > 0.9 * geom.length, (res["t"][k], head_x, tail_x)
