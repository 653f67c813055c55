"""Long file: the property-based tests of the three physics packages share one set of strategies.

Property-based tests (issue 8, hardening): for random valid geometries, media, magnet and
robot states the plant's right-hand side is finite, its resistance matrix symmetric positive
definite and the dissipation non-negative; the actuator's field is finite and consistent; the
tracker's noise is a deterministic function of its seed and frame number.

Every test runs a fixed, derandomised set of examples without an example database, so the
outcome does not depend on the machine or on earlier runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from helixcosim.units.plant.helixplant import HelixGeometry, PlantModel, PlantParams
from helixcosim.units.plant.helixplant import kernels as K
from helixcosim.units.plant.helixplant.magnet import field as plant_field
from helixcosim.units.actuator.rpmactuator import (ActuatorInputs, ActuatorParams, RpmActuatorModel, dipole_field,
                         field_axis_for_spin_axis, h_inverse, spin_axis_for_field_axis)
from helixcosim.units.tracker.camtracker import (CAM1_AXES, CAM2_AXES, Camera, CameraConfig, StereoTracker, fuse,
                        helix_axis)

#: shared settings: deterministic (derandomised, no database), no deadline (slow CI)
COMMON = dict(deadline=None, derandomize=True, database=None, print_blob=True,
              phases=(Phase.explicit, Phase.generate, Phase.shrink),
              suppress_health_check=[HealthCheck.too_slow])

BETA_MAX = math.pi / 2 - 1e-2  # keep away from the ZYX singularity beta = +-pi/2


# ----------------------------------------------------------------------------- strategies
def log_uniform(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Floats whose log10 is uniform on [log10 lo, log10 hi]."""
    return st.floats(math.log10(lo), math.log10(hi)).map(lambda e: 10.0 ** e)


@st.composite
def unit_vectors(draw) -> np.ndarray:
    v = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
    n = float(np.linalg.norm(v))
    assume(n > 1e-3)
    return v / n


@st.composite
def geometries(draw) -> HelixGeometry:
    """Slender helices: pitch angle 10-80 deg, 0.5-12 turns, a/R <= 0.5 (RFT coefficients of
    both models are then positive), any head size, position and moment direction."""
    R = draw(log_uniform(0.1e-3, 3e-3))
    theta = math.radians(draw(st.floats(10.0, 80.0)))
    pitch = 2 * math.pi * R / math.tan(theta)
    turns = draw(st.floats(0.5, 12.0))
    a = R * draw(st.floats(0.01, 0.5))
    r_head = R * draw(log_uniform(0.2, 3.0))
    length = turns * pitch
    head_pos = draw(st.floats(-3.0 * r_head, length))  # behind the tail (default) or inside it
    return HelixGeometry(length=length, pitch=pitch, helix_radius=R, filament_radius=a,
                         handedness=draw(st.sampled_from((1, -1))), head_radius=r_head,
                         head_position=head_pos, rho_head=draw(st.floats(1000.0, 9000.0)),
                         rho_tail=draw(st.floats(500.0, 3000.0)),
                         moment_direction=tuple(draw(unit_vectors()) * draw(log_uniform(0.1, 10))))


def robot_states() -> st.SearchStrategy[np.ndarray]:
    """(x, y, z, alpha, beta, gamma) anywhere in a 0.2 m box, any roll and yaw, |beta| < 89.4 deg."""
    pos = st.floats(-0.1, 0.1)
    ang = st.floats(-2 * math.pi, 2 * math.pi)
    return st.tuples(pos, pos, pos, ang, st.floats(-BETA_MAX, BETA_MAX), ang).map(np.array)


@st.composite
def plant_cases(draw, gel=None, one_medium=False):
    """A valid plant model with a state, magnet inputs (p_m, M, Omega) and the field rate.

    The interface plane passes anywhere within about one robot size of the CoM (often through
    the robot); the magnet is 3 mm (or 2.5 head radii) to 0.3 m from the head in any direction.
    """
    geom = draw(geometries())
    x = draw(robot_states())
    reach = geom.length + 2 * geom.head_radius + geom.helix_radius
    normal = draw(unit_vectors()) * draw(log_uniform(0.1, 10.0))
    offset = draw(st.floats(-1.5, 1.5)) * reach
    point = x[:3] + offset * normal / np.linalg.norm(normal)
    medium2 = draw(st.sampled_from(("newtonian", "gel"))) if gel is None else \
        ("gel" if gel else "newtonian")
    eta1 = draw(log_uniform(1e-3, 100.0))
    kw = dict(
        geometry=geom,
        n_segments=draw(st.integers(4, 300)),
        drag_model=draw(st.sampled_from(("lighthill", "gray_hancock"))),
        eta1=eta1,
        eta2=eta1 if one_medium else draw(log_uniform(1e-3, 100.0)),
        rho1=draw(st.floats(700.0, 2000.0)),
        rho2=draw(st.floats(700.0, 2000.0)),
        medium2_model=medium2,
        eta_gel=draw(log_uniform(1e-3, 100.0)),
        E_gel=draw(st.sampled_from((0.0, 688.0))) if draw(st.booleans())
        else draw(st.floats(0.0, 5000.0)),
        interface_point=tuple(point.tolist()),
        interface_normal=tuple(normal.tolist()),
        interface_width=0.0 if draw(st.booleans()) else draw(log_uniform(1e-6, 3e-3)),
        m_head=draw(log_uniform(1e-5, 1e-2)),
        magnetic_force=draw(st.booleans()),
        gravity=draw(st.booleans()),
        g=draw(st.floats(0.0, 20.0)),
        buoyancy_torque_printed=draw(st.booleans()),
        position_mode=draw(st.sampled_from((0, 1))),
    )
    params = PlantParams(**kw)
    assert params.problems() == []
    model = PlantModel(params)
    R = K.rotation(x[3], x[4], x[5], False)[0]
    head = x[:3] + R @ model.head
    dist = draw(log_uniform(max(3e-3, 2.5 * geom.head_radius), 0.3))
    pabs = head + dist * draw(unit_vectors())
    pm = pabs - x[:3] if params.position_mode == 1 else pabs
    M = draw(unit_vectors()) * draw(log_uniform(0.1, 100.0))
    Om = draw(unit_vectors()) * (0.0 if draw(st.booleans()) else draw(log_uniform(0.1, 300.0)))
    return PlantCase(params, x, pm, M, Om, model)


@dataclass(frozen=True)
class PlantCase:
    """A plant example; its repr (in a falsifying example) shows the parameters and inputs."""

    params: PlantParams
    x: np.ndarray
    pm: np.ndarray
    M: np.ndarray
    Om: np.ndarray
    model: PlantModel = field(repr=False)

    def __iter__(self):
        return iter((self.model, self.x, self.pm, self.M, self.Om))


def unit_scaling(model: PlantModel) -> np.ndarray:
    """diag(1, 1, 1, 1/L, 1/L, 1/L): D M D has every entry in N s/m."""
    L = model.params.geometry.length + model.params.geometry.head_radius
    return np.array([1.0, 1.0, 1.0, 1 / L, 1 / L, 1 / L])


def check_spd(Mres: np.ndarray, d: np.ndarray) -> float:
    """Assert that Mres is symmetric (1e-12 relative) and positive definite; return the least
    eigenvalue of the diagonally equilibrated matrix (unit diagonal)."""
    Ms = d[:, None] * Mres * d[None, :]
    scale = np.abs(Ms).max()
    assert np.all(np.isfinite(Ms)) and scale > 0
    asym = np.abs(Ms - Ms.T).max() / scale
    assert asym <= 1e-12, f"asymmetry {asym:.3e}"
    diag = np.diag(Ms)
    assert np.all(diag > 0), diag
    E = Ms / np.sqrt(diag[:, None] * diag[None, :])
    E = 0.5 * (E + E.T)
    np.linalg.cholesky(E)  # raises LinAlgError when not positive definite
    lam = np.linalg.eigvalsh(E)
    assert lam[0] > 1e-10, f"equilibrated eigenvalues {lam}"
    return float(lam[0])


def own_spin(case) -> float:
    """The robot's spin rate about its own axis in this case's balance [rad/s] (the gel's
    resistance depends on it)."""
    model, x, pm, M, Om = case
    _, _, info = model.rhs(x, pm, M, Om, aux=True)
    return float(info["omega"] @ info["axis"])


# ------------------------------------------------------------ 1. resistance matrix is SPD
@settings(max_examples=150, **COMMON)
@given(plant_cases())
def test_resistance_matrix_symmetric_positive_definite(case):
    model, x, pm, M, Om = case
    d = unit_scaling(model)
    Mb = model.resistance_matrix(x, own_spin(case), frame="body")
    Ml = model.resistance_matrix(x, own_spin(case), frame="lab")
    check_spd(Mb, d)
    check_spd(Ml, d)


@settings(max_examples=80, **COMMON)
@given(plant_cases(), unit_vectors(), st.floats(-math.pi, math.pi))
def test_resistance_unchanged_when_the_whole_scene_is_rotated(case, axis, angle):
    """Rotate the robot and the interface plane together by Q (about the lab origin): the body
    matrix must not change, and the lab one must turn into T_Q M T_Qᵀ. The rotated pose is
    re-expressed in Euler angles by scipy, so the kernel's angle convention, its placing of
    the segments in the lab and its interface test are all exercised, none assumed."""
    from scipy.spatial.transform import Rotation

    model, x, pm, M, Om = case
    p = model.params
    assume(model.width > 0)  # a sharp step may flip a segment lying on the plane by rounding
    Q = Rotation.from_rotvec(angle * axis).as_matrix()
    R = K.rotation(x[3], x[4], x[5], False)[0]
    g2, b2, a2 = Rotation.from_matrix(Q @ R).as_euler("ZYX")   # R = Rz(γ) Ry(β) Rx(α)
    assume(abs(b2) < BETA_MAX)
    y = np.concatenate([Q @ x[:3], [a2, b2, g2]])
    turned = PlantModel(replace(p, interface_point=tuple(Q @ np.asarray(p.interface_point)),
                                interface_normal=tuple(Q @ np.asarray(p.interface_normal))))
    spin = own_spin(case)
    d = unit_scaling(model)
    Mb, Mb2 = (d[:, None] * m.resistance_matrix(z, spin, frame="body") * d[None, :]
               for m, z in ((model, x), (turned, y)))
    scale = np.abs(Mb).max()
    tol = (1e-11 + 1e-15 / model.width) * scale
    assert np.abs(Mb2 - Mb).max() <= tol
    T = np.zeros((6, 6))
    T[:3, :3] = T[3:, 3:] = Q
    Ml = d[:, None] * model.resistance_matrix(x, spin, frame="lab") * d[None, :]
    Ml2 = d[:, None] * turned.resistance_matrix(y, spin, frame="lab") * d[None, :]
    assert np.abs(Ml2 - T @ Ml @ T.T).max() <= tol


@settings(max_examples=60, **COMMON)
@given(plant_cases(gel=True), st.floats(-200.0, 200.0))
def test_gel_resistance_matrix_positive_definite(case, spin):
    """The gel's eta_s W2 + (eta_r - eta_s) Qᵀ W2 Q is a sum of positive semi-definite terms
    (eta_r >= eta_s): symmetric positive definite at every spin rate, also below the floor."""
    model, x, pm, M, Om = case
    check_spd(model.resistance_matrix(x, spin, frame="body"), unit_scaling(model))


@pytest.mark.parametrize("E_gel", [-1.0, float("nan"), float("inf")])
def test_bad_gel_modulus_refused(E_gel):
    problems = PlantParams(medium2_model="gel", E_gel=E_gel).problems()
    assert any(p.startswith("E_gel") for p in problems), problems
    with pytest.raises(ValueError, match="E_gel"):
        PlantModel(PlantParams(medium2_model="gel", E_gel=E_gel))


# ------------------------------------------------------- 2. dissipation U^T R U >= 0, > 0
@settings(max_examples=80, **COMMON)
@given(plant_cases(), st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 6), min_size=1, max_size=8))
def test_dissipation_positive_for_random_twists(case, twists):
    model, x, pm, M, Om = case
    Mb = model.resistance_matrix(x, own_spin(case), frame="body")
    L = model.params.geometry.length
    units = np.array([1e-3, 1e-3, 1e-3, 1e-3 / L, 1e-3 / L, 1e-3 / L])  # mm/s, mm/s over L
    # the least-dissipating direction of the equilibrated matrix is the hardest twist
    d = unit_scaling(model)
    Ms = d[:, None] * Mb * d[None, :]
    s = 1 / np.sqrt(np.diag(Ms))
    w, V = np.linalg.eigh(s[:, None] * Ms * s[None, :])
    hardest = d * s * V[:, 0] * 1e-3
    for tw in [np.array(t) * units for t in twists] + [hardest]:
        pb = tw @ Mb @ tw
        if not tw.any():
            assert pb == 0.0
            continue
        assert pb > 0, f"dissipation {pb!r} <= 0 for twist {tw.tolist()}"


# ------------------------------------------ 3. right-hand side finite, status OK, J finite
@settings(max_examples=150, **COMMON)
@given(plant_cases())
def test_rhs_finite_and_status_ok(case):
    model, x, pm, M, Om = case
    g = np.empty(6)
    J = np.zeros((6, K.NZ))
    aux = np.zeros(K.N_AUX)
    status = K.rhs(x, np.ascontiguousarray(pm), np.ascontiguousarray(M),
                   np.ascontiguousarray(Om), model.arrays, True, True, g, J, aux)
    assert status == K.OK
    assert np.all(np.isfinite(g)), g
    assert np.all(np.isfinite(J)), np.argwhere(~np.isfinite(J))
    assert np.all(np.isfinite(aux)), np.argwhere(~np.isfinite(aux))
    # the public wrapper (raises on a bad status) returns the same numbers
    g2, J2, info = model.rhs(x, pm, M, Om, jac=True, aux=True)
    g3, _, _ = model.rhs(x, pm, M, Om)
    assert np.array_equal(g2, g) and np.array_equal(J2, J)
    assert np.array_equal(g3, g)  # asking for J and diagnostics does not change g
    assert 0.0 <= info["head_sigma"] <= 1.0 and 0.0 <= info["tail_fraction"] <= 1.0


# --------------------------- 4. power delivered to the fluid by the drag is non-negative
def external_wrench(model: PlantModel, x: np.ndarray, info: dict) -> np.ndarray:
    """(F, tau) about the CoM in the lab frame, summed here from the kernel's F_m, tau_m and the
    model's mass, volume and centre of volume (gravity at the CoM, buoyancy at the CoV or Eq. 5
    as printed): the kernel's assembly of the load, for random robots.  The loads themselves
    (those masses and centres, gravity, buoyancy, the magnetic pull) are checked against hand
    calculations in test_loads_by_hand.py."""
    p = model.params
    R = info["R"]
    hl, cvl = R @ model.head, R @ model.cov
    rho_f = p.rho1 + (p.rho2 - p.rho1) * info["head_sigma"]
    gvec = np.array([0.0, 0.0, -p.g]) if p.gravity else np.zeros(3)
    net = model.mass - rho_f * model.volume
    F_g = net * gvec
    fb = F_g if p.buoyancy_torque_printed else -rho_f * model.volume * gvec
    F = info["F_m"] + F_g
    tau = info["tau_m"] + np.cross(hl, info["F_m"]) + np.cross(cvl, fb)
    return np.concatenate([F, tau])


@settings(max_examples=150, **COMMON)
@given(plant_cases())
def test_drag_power_non_negative_and_balances_load(case):
    model, x, pm, M, Om = case
    _, _, info = model.rhs(x, pm, M, Om, aux=True)
    v = np.concatenate([info["U"], info["omega"]])  # lab twist the right-hand side returns
    Ml = model.resistance_matrix(x, own_spin(case), frame="lab")
    drag = -Ml @ v  # (F_drag, T_drag), the fluid's force and torque on the robot
    f = external_wrench(model, x, info)
    # the drag is what balances the load (Stokes: no inertia), checked in consistent units
    d = unit_scaling(model)
    ds = 1 / d
    resid = (drag + f) * d
    scale = np.abs(f * d).max() + np.abs((d[:, None] * Ml * d[None, :]) @ (v * ds)).max()
    assert np.abs(resid).max() <= 1e-8 * scale, (resid, scale)
    power = -(drag[:3] @ info["U"]) - (drag[3:] @ info["omega"])
    assert power >= 0.0, power
    # and it is the power the load delivers, > 0 whenever there is a load
    p_load = f @ v
    if np.abs(f * d).max() > 0:
        assert p_load > 0.0, p_load
        assert power == pytest.approx(p_load, rel=1e-6)


# ----------------------------- 5. media: the plane matters only through relative position
@settings(max_examples=60, **COMMON)
@given(plant_cases(), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05))
def test_resistance_invariant_under_shift_along_interface(case, s1, s2):
    model, x, pm, M, Om = case
    n = model.n_if
    t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    y = x.copy()
    y[:3] += s1 * t1 + s2 * t2
    assume(model.width > 0)  # a sharp step may flip a segment lying on the plane by rounding
    d = unit_scaling(model)
    A = d[:, None] * model.resistance_matrix(x, own_spin(case), frame="body") * d[None, :]
    B = d[:, None] * model.resistance_matrix(y, own_spin(case), frame="body") * d[None, :]
    err = np.abs(A - B).max() / np.abs(A).max()
    # the signed distances change by rounding only: ~1e-17 m / w in each weight
    assert err <= 1e-12 + 1e-15 / model.width, err


@settings(max_examples=60, **COMMON)
@given(plant_cases(gel=False, one_medium=True))
def test_equal_media_make_interface_irrelevant(case):
    """With eta1 = eta2 the matrix is eta times the one-medium matrix, wherever the plane is."""
    model, x, pm, M, Om = case
    p = model.params
    Mres = model.resistance_matrix(x, own_spin(case), frame="body")
    one = p.eta1 * (model.W_tail + model.W_head)
    d = unit_scaling(model)
    err = np.abs(d[:, None] * (Mres - one) * d[None, :]).max()
    assert err <= 1e-12 * np.abs(d[:, None] * one * d[None, :]).max()


# ------------------------------------------------------------------------- actuator
@st.composite
def field_points(draw):
    r = draw(unit_vectors()) * draw(log_uniform(3e-3, 0.3))
    M = draw(unit_vectors()) * draw(log_uniform(0.1, 100.0))
    return r, M


@settings(max_examples=200, **COMMON)
@given(field_points(), unit_vectors())
def test_actuator_field_finite_and_consistent(rM, axis):
    r, M = rM
    B = dipole_field(M, r)
    assert np.all(np.isfinite(B))
    # |B| lies between the 1x and 2x field of the dipole (eigenvalues of H are 2, -1, -1)
    b1 = 1e-7 * np.linalg.norm(M) / np.linalg.norm(r) ** 3
    assert b1 * (1 - 1e-8) <= np.linalg.norm(B) <= 2 * b1 * (1 + 1e-8)
    # the plant's independent implementation (mu0 = 4 pi 1e-7 there, CODATA here: 5e-10)
    assert np.allclose(plant_field(r, M), B, rtol=1e-8, atol=1e-8 * np.linalg.norm(B))
    # Eq. 3: a magnet spinning about `axis` (M perpendicular to it) makes a field
    # perpendicular to H^-1 axis, and the two axis maps are inverses of each other
    Mp = M - axis * (axis @ M)
    assume(np.linalg.norm(Mp) > 1e-3 * np.linalg.norm(M))
    w_h = field_axis_for_spin_axis(r, axis)
    Bp = dipole_field(Mp, r)
    assert abs(Bp @ w_h) <= 1e-12 * np.linalg.norm(Bp)
    assert np.allclose(h_inverse(r) @ axis / np.linalg.norm(h_inverse(r) @ axis), w_h, atol=1e-15)
    assert np.allclose(spin_axis_for_field_axis(r, w_h), axis, atol=1e-12)


@st.composite
def actuator_setups(draw):
    mode = draw(st.sampled_from((0, 1, 2, 3)))
    if mode in (1, 2):  # radial modes: offset perpendicular to x
        phi = draw(st.floats(0.0, 2 * math.pi))
        off = (0.0, math.cos(phi), math.sin(phi))
    else:
        off = tuple(draw(unit_vectors()).tolist())
    kw = dict(mode=mode, f=draw(st.floats(-20.0, 20.0)), p=draw(st.floats(0.03, 0.3)),
              moment=draw(log_uniform(0.1, 100.0)), offset_x=off[0], offset_y=off[1],
              offset_z=off[2], spin_sign=draw(st.sampled_from((-1, 1))),
              phase0=draw(st.floats(-10.0, 10.0)), start_at_rest=draw(st.booleans()),
              use_f_cmd=draw(st.booleans()), travel_speed=draw(st.floats(-5e-3, 5e-3)),
              cmd_kind=draw(st.sampled_from((0, 1))), axis_from_field=draw(st.booleans()),
              axis_tau=draw(log_uniform(1e-3, 1.0)))
    ax0 = draw(unit_vectors())
    kw.update(axis0_x=ax0[0], axis0_y=ax0[1], axis0_z=ax0[2])
    params = ActuatorParams.from_mapping(**kw)
    assert params.problems() == [], params.problems()
    ac, fa = draw(unit_vectors()), draw(unit_vectors())
    pos = draw(st.tuples(*[st.floats(-0.3, 0.3)] * 3))
    vel = draw(st.tuples(*[st.floats(-0.05, 0.05)] * 3))
    inputs = ActuatorInputs.from_mapping(
        f_cmd=draw(st.floats(-20.0, 20.0)),
        **{f"axis_cmd_{c}": ac[i] for i, c in enumerate("xyz")},
        **{f"field_axis_{c}": fa[i] for i, c in enumerate("xyz")},
        **{f"pos_cmd_{c}": pos[i] for i, c in enumerate("xyz")},
        **{f"vel_cmd_{c}": vel[i] for i, c in enumerate("xyz")},
        robot_x=draw(st.floats(-0.05, 0.05)), robot_y=draw(st.floats(-0.05, 0.05)),
        robot_z=draw(st.floats(-0.05, 0.0)))
    h = draw(log_uniform(1e-3, 0.05))
    return params, inputs, h, draw(st.integers(1, 6))


@settings(max_examples=60, **COMMON)
@given(actuator_setups())
def test_actuator_outputs_finite_and_consistent(setup):
    params, inputs, h, n = setup
    model = RpmActuatorModel(params)
    state = model.initial_state()
    rows = [model.outputs(state)]
    for _ in range(n):
        state, _ = model.step(state, inputs, h)
        rows.append(model.outputs(state))
    for out in rows:
        bad = [k for k, v in out.items() if not math.isfinite(v)]
        assert not bad, bad
        m = np.array([out[f"magnet_m{c}"] for c in "xyz"])
        a = np.array([out[f"spin_axis_{c}"] for c in "xyz"])
        assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-12)
        assert np.linalg.norm(m) == pytest.approx(model.moment, rel=1e-12)
        assert abs(m @ a) <= 1e-12 * model.moment  # moment perpendicular to the spin axis
        if model.mode in (2, 3):  # ideal control: the output is the offset p * e
            pos = np.array([out[f"magnet_{c}"] for c in "xyz"])
            assert np.allclose(pos, model.p * model.offset_dir, rtol=0, atol=1e-15)
        # the field the robot sees at the reference distance, B(p e) in [1x, 2x] b_ref
        B = dipole_field(m, -model.p * model.offset_dir)
        assert out["b_ref"] * (1 - 1e-9) <= np.linalg.norm(B) <= 2 * out["b_ref"] * (1 + 1e-9)
    # deterministic: a second run gives bit-identical outputs
    state = model.initial_state()
    again = [model.outputs(state)]
    for _ in range(n):
        state, _ = model.step(state, inputs, h)
        again.append(model.outputs(state))
    assert again == rows


# -------------------------------------------------------------------------- tracker
@st.composite
def camera_configs(draw, axes, name):
    return CameraConfig(axes=axes, name=name, fps=draw(st.floats(10.0, 240.0)),
                        latency=draw(st.floats(0.0, 0.05)), sigma=draw(log_uniform(1e-6, 1e-3)),
                        fov=draw(st.floats(0.02, 0.2)), resolution=draw(st.floats(100.0, 4000.0)),
                        p_drop=draw(st.floats(0.0, 0.5)), p_outlier=draw(st.floats(0.0, 0.5)),
                        outlier_sigma=draw(st.floats(0.0, 1e-2)),
                        axis_sigma=draw(st.floats(1e-4, 0.1)))


def poses():
    return st.tuples(robot_states(), robot_states())


def run_tracker(c1, c2, seed, pose, t_end, n):
    tr = StereoTracker(c1, c2, seed)
    h = t_end / n
    for k in range(n):
        p = pose[0] if k < n // 2 else pose[1]
        tr.advance(k * h, h, p[:3], p[3:])
    return tr.outputs()


@settings(max_examples=40, **COMMON)
@given(camera_configs(CAM1_AXES, "cam1"), camera_configs(CAM2_AXES, "cam2"),
       st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1), poses(), st.integers(4, 30))
def test_tracker_noise_deterministic_for_seed(c1, c2, seed, other, pose, n):
    a = run_tracker(c1, c2, seed, pose, 0.5, n)
    b = run_tracker(c1, c2, seed, pose, 0.5, n)
    assert a == b  # same seed, same inputs: bit-identical
    for v in a.values():
        assert math.isfinite(v)
    assert np.linalg.norm([a["axis_x"], a["axis_y"], a["axis_z"]]) == pytest.approx(1.0, abs=1e-12)
    if seed != other:  # the axis noise is never quantised: another seed gives another axis
        c = run_tracker(c1, c2, other, pose, 0.5, n)
        if min(a["cam1_frame"], a["cam2_frame"], c["cam1_frame"], c["cam2_frame"]) >= 0:
            assert [a[f"axis_{q}"] for q in "xyz"] != [c[f"axis_{q}"] for q in "xyz"]


@settings(max_examples=40, **COMMON)
@given(camera_configs(CAM1_AXES, "cam1"), st.integers(0, 2**32), robot_states(),
       st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_camera_noise_independent_of_drop_and_outlier_rates(cfg, seed, pose, p_drop, p_out):
    """Each frame draws a fixed block of random numbers: the noise of a frame that is clean
    (neither dropped nor an outlier) in both runs is the same, whatever the rates."""
    a = Camera(cfg, np.random.default_rng(seed))
    b = Camera(replace(cfg, p_drop=p_drop, p_outlier=p_out), np.random.default_rng(seed))
    axis = helix_axis(*pose[3:])
    for k in range(20):
        fa, fb = a.capture(k, pose[:3], axis), b.capture(k, pose[:3], axis)
        assert np.array_equal(fa.axis, fb.axis)
        if not (fa.dropped or fa.outlier or fb.dropped or fb.outlier):
            assert np.array_equal(fa.position, fb.position)


@settings(max_examples=40, **COMMON)
@given(camera_configs(CAM1_AXES, "cam1"), camera_configs(CAM2_AXES, "cam2"),
       st.integers(0, 1000), robot_states(), st.integers(1, 12), st.integers(1, 12))
def test_tracker_result_independent_of_communication_step(c1, c2, seed, pose, n1, n2):
    t_end = 0.25
    a = run_tracker(c1, c2, seed, (pose, pose), t_end, n1 * 3)
    b = run_tracker(c1, c2, seed, (pose, pose), t_end, n2 * 5)
    # the frames visible at t_end, and so everything shown, do not depend on the step
    assert a == b


@settings(max_examples=60, **COMMON)
@given(camera_configs(CAM1_AXES, "cam1"), camera_configs(CAM2_AXES, "cam2"),
       st.integers(0, 1000), robot_states())
def test_noise_free_tracker_within_half_a_pixel(c1, c2, seed, pose):
    c1 = replace(c1, sigma=0.0, p_outlier=0.0, p_drop=0.0)
    c2 = replace(c2, sigma=0.0, p_outlier=0.0, p_drop=0.0)
    out = run_tracker(c1, c2, seed, (pose, pose), 0.2, 10)
    assert out["est_valid"]
    tol1, tol2 = 0.5 * c1.pixel * (1 + 1e-9), 0.5 * c2.pixel * (1 + 1e-9)
    assert abs(out["cam1_x"] - pose[0]) <= tol1 and abs(out["cam1_y"] - pose[1]) <= tol1
    assert abs(out["cam2_y"] - pose[1]) <= tol2 and abs(out["cam2_z"] - pose[2]) <= tol2
    # the fused y is a convex combination of the two cameras' y
    lo, hi = sorted((out["cam1_y"], out["cam2_y"]))
    assert lo - 1e-15 <= out["est_y"] <= hi + 1e-15


@settings(max_examples=100, **COMMON)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), log_uniform(1e-12, 1.0), log_uniform(1e-12, 1.0))
def test_fuse_is_a_convex_combination(m1, m2, v1, v2):
    y = fuse(m1, v1, m2, v2)
    assert min(m1, m2) - 1e-15 <= y <= max(m1, m2) + 1e-15
    # nearer to the measurement with the smaller variance
    if v1 < v2:
        assert abs(y - m1) <= abs(y - m2) + 1e-15
    assert fuse(m1, v1, None, v2) == m1 and fuse(None, v1, m2, v2) == m2


def test_advance_accepts_plain_index_tuples_like_a_sens_index():
    """kernels.advance with a plain tuple of index arrays (converted for the call) gives the
    same step as with the integrator's prebuilt SensIndex."""
    import gc
    from helixcosim.units.plant.helixplant import radial_magnet
    model = PlantModel(PlantParams(eta1=5.0, eta2=5.0))
    mag = radial_magnet(3.0, 0.075, 18.89, sense=-1.0, offset_mode=True)
    c = np.ascontiguousarray
    args = (c(mag.pos), c(mag.vel), c(mag.moment), c(mag.spin), c(mag.d_pos), c(mag.d_vel),
            c(mag.d_moment), c(mag.d_spin))
    idx = ([0, 1], [0, 1], [15], [2])  # f, p and eta1 into columns 0, 1, 2
    out = []
    for sens in (K.SensIndex(idx), tuple(np.array(a, dtype=np.int64) for a in idx)):
        x, S = np.zeros(6), np.zeros((6, 3))
        gc.collect()
        st, done = K.advance(x, S, 4, 2.5e-3, *args, sens, model.arrays)
        assert (st, done) == (K.OK, 4)
        out.append((x, S))
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])
    assert np.abs(out[0][1]).max() > 0
