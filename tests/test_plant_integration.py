"""The plant's error-controlled step: hp_step's embedded estimate, its refinement,
the magnet as a body (contact ends the run), the admissibility checks (Reynolds, stall) and the
HelixPlant FMU's outcome outputs (units/OUTCOMES.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from helixcosim.units.plant import helixplant as P
from helixcosim.units.plant.helixplant import kernels as K
from helixcosim.cosim.units import InProcessUnit

H = 0.01
FIG2_MAGNET = P.radial_magnet(5.0, 0.075, 18.89, offset_mode=True)
#: a magnet 30 mm above the robot, not moving (position_mode 0): the robot is pulled up to it
NEAR = P.MagnetState(np.array([0.0, 0.0, 0.03]), np.zeros(3), np.array([0.0, 18.89, 0.0]),
                     np.array([-2 * np.pi * 5.0, 0.0, 0.0]))


def fig2_state(t_end=0.5):
    """The fig2-like robot's state after ``t_end`` s (fixed-step RK4)."""
    model = P.PlantModel(P.PlantParams())
    integ = P.PlantIntegrator(model, np.zeros(6))
    for i in range(int(round(t_end / H))):
        integ.advance(H, FIG2_MAGNET.advanced(i * H))
    return model, integ.x.copy()


def raw_opts(h):
    """One substep of h whose err is the raw estimate max |e_i| (atol 1, rtol 0)."""
    return K.StepOpts(0.0, 1.0, 1.0, h, 1, 0.0, 0.0, 0.0, 0.0)


# ---------------------------------------------------------------- the estimate
def test_estimate_is_fourth_order_in_the_substep():
    """e = dt/6 (k4 - k5) is RK4 minus its third-order FSAL companion: O(dt^4) per substep, so
    halving the substep divides it by 16 as dt -> 0."""
    model, x0 = fig2_state()
    errs = []
    for h in (2e-3, 1e-3, 5e-4, 2.5e-4):
        integ = P.PlantIntegrator(model, x0)
        info = integ.step(h, FIG2_MAGNET.advanced(0.5), opts=raw_opts(h))
        assert info.substeps == 1 and info.rejected == 0
        errs.append(info.err)
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all(np.diff(ratios) > 0), ratios  # tending to 16 from below
    assert 13.0 < ratios[-1] < 17.0, ratios


def test_an_accepted_step_is_bit_identical_to_the_fixed_rk4():
    """Where ceil(h / max_step) substeps pass the default tolerances, hp_step is hp_advance:
    the same state and tangents to the bit (the FSAL k5 is the next substep's k1)."""
    model = P.PlantModel(P.PlantParams())
    # two directions: the magnet's own f column and eta1's seed
    a = P.PlantIntegrator(model, np.zeros(6), ("", "eta1"))
    b = P.PlantIntegrator(model, np.zeros(6), ("", "eta1"))
    mag = P.seeded_magnet(FIG2_MAGNET, ("f", "eta1"))
    for i in range(100):
        a.advance(H, mag.advanced(i * H))
        info = b.step(H, mag.advanced(i * H))
        assert info.rejected == 0 and info.substeps == 2 and 0 < info.err <= 1.0
        # four stages per substep, the last k5 and the coarse step of the doubling check (its k1 is
        # the pair's first k1)
        assert info.n_rhs == 4 * 2 + 1 + 3
    assert np.array_equal(a.x, b.x) and np.array_equal(a.T, b.T) and np.all(a.T[:, 0] != 0)


def test_the_estimate_catches_a_step_the_fixed_policy_accepted():
    """The magnet 30 mm above the robot: the old fixed policy (ceil(h / max_step) = 2 substeps)
    is 1e-5 m off a reference of 512 substeps; hp_step rejects its first attempts and lands
    within its tolerance (atol = 1e-7 m per substep) of the reference."""
    model = P.PlantModel(P.PlantParams(position_mode=0))
    fixed, ref, ctl = (P.PlantIntegrator(model, np.zeros(6)) for _ in range(3))
    fixed.advance(H, NEAR, 2)
    ref.advance(H, NEAR, 512)
    info = ctl.step(H, NEAR)
    assert info.rejected >= 1 and info.substeps > 2 and info.err <= 1.0
    err_fixed = np.abs(fixed.x - ref.x)[:3].max()
    err_ctl = np.abs(ctl.x - ref.x)[:3].max()
    tol = model.params.atol * info.substeps  # the sum of the accepted local tolerances
    assert err_fixed > 5 * tol and err_fixed > 500 * err_ctl, (err_fixed, err_ctl, tol)
    assert err_ctl < tol, (err_ctl, tol)


def _low_viscosity_run(rtol):
    model = P.PlantModel(P.PlantParams(eta1=0.1, eta2=0.1, rtol=rtol, atol=1e-9, atol_angle=1e-7))
    integ = P.PlantIntegrator(model, np.zeros(6))
    bound = np.zeros(6)
    for i in range(20):
        info = integ.step(H, FIG2_MAGNET.advanced(i * H))
        tol = np.where(np.arange(6) < 3, model.params.atol, model.params.atol_angle) + rtol * np.abs(integ.x)
        bound += info.substeps * info.err * tol  # the local errors the estimate admits, summed
    return integ.x, bound


def test_halving_rtol_changes_a_converged_run_by_less_than_the_estimate():
    """0.1 Pa s (the error control refines every step): halving rtol moves the result by less
    than the sum of the local error estimates of the run."""
    x1, bound = _low_viscosity_run(1e-7)
    x2, _ = _low_viscosity_run(5e-8)
    assert np.all(np.isfinite(x1)) and np.any(x1 != x2)
    assert np.all(np.abs(x1 - x2) < bound), (np.abs(x1 - x2), bound)


def test_tangents_with_refinement_match_central_differences():
    """The tangents are integrated on the accepted substeps: d x / d eta1 matches central
    differences of whole error-controlled runs (0.1 Pa s, every step refined)."""
    def run(eta1, seeds=()):
        model = P.PlantModel(P.PlantParams(eta1=eta1, eta2=0.1))
        integ = P.PlantIntegrator(model, np.zeros(6), seeds)
        mag = P.seeded_magnet(FIG2_MAGNET, seeds)
        subs = []
        for i in range(10):
            subs.append(integ.step(H, mag.advanced(i * H)).substeps)
        return integ, subs
    base, subs = run(0.1, ("eta1",))
    d = 1e-6
    plus, sp = run(0.1 + d)
    minus, sm = run(0.1 - d)
    assert max(subs) > 2 and sp == subs == sm  # the same substeps: the same discrete map
    fd = (plus.x - minus.x) / (2 * d)
    assert np.allclose(base.T[:, 0], fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())


def test_a_tolerance_that_cannot_be_met_leaves_the_state():
    model = P.PlantModel(P.PlantParams(position_mode=0, magnet_radius=0.0, magnet_height=0.0))
    integ = P.PlantIntegrator(model, np.zeros(6))
    with pytest.raises(P.ToleranceError, match=r"within max_substeps = 3.*estimate.*magnet's centre"):
        integ.step(H, NEAR, max_substeps=3)
    assert np.array_equal(integ.x, np.zeros(6))


# ---------------------------------------------------------------- the magnet as a body
@pytest.mark.parametrize("p,axis,expect", [
    ((0.0, 0.0, 0.03), (0, 0, 1), 0.02),            # on the axis, beyond the face
    ((0.05, 0.0, 0.0), (0, 0, 1), 0.05 - 0.0175),   # in the mid-plane, beyond the rim
    ((0.03, 0.0, 0.02), (0, 0, 2), math.hypot(0.0125, 0.01)),  # beyond the edge (axis not unit)
    ((0.0, 0.0, 0.004), (0, 0, 1), -0.006),         # inside, nearer the face
    ((0.015, 0.0, 0.0), (0, 0, 1), -0.0025),        # inside, nearer the rim
    ((0.0, 0.05, 0.0), (0, 0, 0), 0.05 - math.hypot(0.0175, 0.01)),  # no spin: bounding sphere
])
def test_body_distance_closed_form(p, axis, expect):
    assert K.body_distance(p, (0.0, 0.0, 0.0), axis, 0.0175, 0.02) == pytest.approx(expect, abs=1e-15)


def unit_run(start, n, names=("x", "y", "z", "vx", "vy", "vz", "valid", "terminated", "outcome",
                              "outcome_time", "reynolds", "substeps", "error_estimate", "n_rhs")):
    u = InProcessUnit("HelixPlant", "plant")
    u.initialize(start, 0.0)
    rows = []
    for i in range(n):
        u.do_step(i * H, H)
        rows.append(u.get(list(names)))
    u._drain()
    return np.array(rows, float), u


#: the magnet 45 mm above the robot and still (position_mode 0), a viscous oil: the robot rises
#: to it (the magnet "too slow" for the radial travel) and touches its body after about 4.5 s
CONTACT = {"internal_magnet": True, "position_mode": 0, "magnet_z": 0.045, "eta1": 15.0, "eta2": 15.0}


def test_a_robot_driven_into_the_magnet_ends_with_outcome_reached_magnet():
    rows, u = unit_run(CONTACT, 700)
    term = np.flatnonzero(rows[:, 7])
    assert term.size, "the robot never reached the magnet"
    i = term[0]
    assert rows[i, 8] == 1 and rows[i, 6] == 1  # reached_magnet; valid: the physics up to it holds
    tc = float(rows[i, 9])
    assert i * H < tc <= (i + 1) * H
    # no jump: the speed stays that of a microrobot in oil all the way
    speeds = np.linalg.norm(rows[: i + 1, 3:6], axis=1)
    assert speeds.max() < 0.05, speeds.max()
    assert np.all(np.abs(np.diff(rows[: i + 1, :3], axis=0)).max(axis=0) < 0.05 * H)
    # the state is held after the contact
    assert np.all(rows[i:, :3] == rows[i, :3]) and np.all(rows[i:, 7] == 1) and np.all(rows[i:, 9] == tc)
    # the contact is real: the head sphere touches the disk (axis along the spin, x) at the end
    model = u.slave._integ.model
    x = u.slave._x
    R, _ = P.model.rotation_zyx(*x[3:6], False)
    head = x[:3] + R @ model.head
    clearance = K.body_distance(head, (0.0, 0.0, 0.045), (1.0, 0.0, 0.0), 0.0175, 0.02)
    assert -1e-4 < clearance <= model.params.geometry.head_radius
    warnings = [m for s, m in u.messages if s == 1]
    assert len(warnings) == 1 and f"the robot reached the magnet at t = {tc!r} s: head" in warnings[0]


def test_a_fig2_like_run_stays_valid():
    rows, _ = unit_run({"internal_magnet": True}, 200)
    assert np.all(rows[:, 6] == 1) and np.all(rows[:, 7] == 0) and np.all(rows[:, 8] == 0)
    assert np.all(rows[:, 11] == 2) and rows[:, 12].max() <= 1.0
    assert 0 < rows[:, 10].max() < 0.1


def test_reynolds_above_the_bound_marks_the_run_invalid():
    """A viscosity of 0.005 Pa s: the robot's Reynolds number |U| L rho / eta exceeds 0.1."""
    start = {"internal_magnet": True, "eta1": 0.005, "eta2": 0.005}
    rows, u = unit_run(start, 30)
    bad = np.flatnonzero(rows[:, 6] == 0)
    assert bad.size and np.all(rows[bad[0]:, 6] == 0)  # latched
    i = bad[0]
    assert rows[i, 8] == 2 and rows[i, 9] == pytest.approx((i + 1) * H) and rows[i, 7] == 0
    # the number is the definition's: speed x (L + 2 head radius) x rho1 / eta1 (medium 1)
    re = np.linalg.norm(rows[:, 3:6], axis=1) * (11.7e-3 + 2 * 0.5715e-3) * 971.0 / 0.005
    assert np.allclose(rows[:, 10], re, rtol=1e-12)
    assert rows[i, 10] > 0.1 and np.all(rows[:i, 10] <= 0.1)
    warnings = [m for s, m in u.messages if s == 1]
    assert len(warnings) == 1 and "Reynolds number" in warnings[0] and "speed" in warnings[0]


def test_stalled_is_bit_identity_under_a_magnet():
    x = np.arange(6.0)
    y = x.copy()
    assert K.stalled(x, y, (0.0, 1.0, 0.0))
    assert not K.stalled(x, y, (0.0, 0.0, 0.0))  # no magnet: nothing drives it
    y[5] = np.nextafter(y[5], 10.0)
    assert not K.stalled(x, y, (0.0, 1.0, 0.0))


def test_state_saved_before_the_contact_replays_bit_identically():
    """fmi2GetFMUstate before the event, run through it, restore, run again: the same rows, the
    same outcome (the outcome attributes are part of the state)."""
    u = InProcessUnit("HelixPlant", "plant")
    u.initialize(CONTACT, 0.0)
    names = ["x", "z", "beta", "valid", "terminated", "outcome", "outcome_time", "substeps"]
    k = 0
    while k < 1000:  # find the contact step
        u.do_step(k * H, H)
        k += 1
        if u.get(["terminated"])[0]:
            break
    contact = k
    assert contact < 1000
    u.reset()
    u.initialize(CONTACT, 0.0)
    for i in range(contact - 5):
        u.do_step(i * H, H)
    state = u.get_state()

    def rest():
        rows = []
        for i in range(contact - 5, contact + 5):
            u.do_step(i * H, H)
            rows.append(u.get(names))
        return rows

    first = rest()
    u.set_state(state)
    second = rest()
    assert first == second and first[-1][4] and first[-1][5] == 1


def test_kernel_bindings_take_lists_as_well_as_arrays():
    """A list argument is converted to an array that must live until the C call returns (a
    pointer to a temporary copy read freed memory: dipole_field of lists gave [0, 5.6e-10, 0]
    instead of the field)."""
    from helixcosim.units.plant.helixplant import kernels as K
    d, M, m = [0.01, -0.02, 0.05], [0.0, 18.89, 0.0], [6.23e-4, 0.0, 0.0]
    arr = lambda v: np.array(v, dtype=float)  # noqa: E731
    # the closed form of the dipole field, B = mu0/(4 pi) (3 (M.d) d / r^5 - M / r^3)
    r = np.linalg.norm(d)
    B_exact = 1e-7 * (3 * np.dot(M, d) * arr(d) / r**5 - arr(M) / r**3)
    for _ in range(50):  # the freed copy is reused by later allocations: repeat with churn
        junk = [np.full(3, 7.0) for _ in range(20)]  # noqa: F841
        assert np.allclose(K.dipole_field(d, M, False)[0], B_exact, rtol=1e-14, atol=0)
        assert np.array_equal(K.dipole_force(d, M, m, False)[0], K.dipole_force(arr(d), arr(M), arr(m), False)[0])
        assert np.array_equal(K.rodrigues([0.1, 0.2, 0.3]), K.rodrigues(arr([0.1, 0.2, 0.3])))
        assert np.array_equal(K.left_jacobian([0.1, 0.2, 0.3]), K.left_jacobian(arr([0.1, 0.2, 0.3])))
