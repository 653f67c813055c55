"""Model-predictive control (issue 18, helixcosim.control.mpc, MpcUnit): the first move against the same
QP solved independently with scipy, the condensed cost against python-control's own, the
constraints in a closed-loop run where they are active (no clipped command), the refusal of
bad parameters and of tangents."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helixcosim.control.controllers import ControllerError, MpcUnit
from helixcosim.control.mpc import PARAMS, MpcCore

H = 1 / 60
NOMINAL = {k: v for k, (v, _, _) in PARAMS.items()} | {"max_angle": 0.5, "p": 0.082}
X_FAR = np.array([2e-3, -1e-3, 0.03, 0.1])   # 2 mm off, 1 mm below, headed away: a large move


def _free(core):
    """The decision variables that enter the cost (u_N only enters the rate limit)."""
    N = core.N
    return np.array([i * (N + 1) + k for i in range(2) for k in range(N)])


def test_condensed_cost_is_python_controls_cost():
    core = MpcCore(H, {**NOMINAL, "mpc_horizon": 5})
    x0 = core.state(X_FAR)
    rng = np.random.default_rng(1)
    core.ocp.x = x0
    for _ in range(3):
        U = rng.normal(size=2 * (core.N + 1)) * 0.1
        ours = U @ core.Hc @ U + 2 * U @ core.Fc @ x0 + x0 @ _gc(core) @ x0
        theirs = core.ocp._cost_function(U)
        assert ours == pytest.approx(theirs, rel=1e-10)


def _gc(core):
    from helixcosim.control.mpc import condensed
    return condensed(core.A, core.B, core.Q, core.R, core.P, core.N)[2]


def test_first_move_is_the_box_constrained_qp_solution():
    """Angle limit active, rate limit loose: the QP min U'HU + 2U'Fx0, |U| <= a, solved as a
    bounded least-squares problem (scipy.optimize.lsq_linear on the Cholesky factor)."""
    from scipy.linalg import cholesky, solve_triangular
    from scipy.optimize import lsq_linear
    amax = 0.05
    core = MpcCore(H, {**NOMINAL, "mpc_horizon": 6, "max_angle": amax, "max_rate": 1e4})
    x0 = core.state(X_FAR)
    u0 = core.solve(x0)[:, 0]
    idx = _free(core)
    Hf, f = core.Hc[np.ix_(idx, idx)], core.Fc[idx] @ x0
    Lc = cholesky(Hf, lower=True)                     # H = L L'
    b = -solve_triangular(Lc, f, lower=True)          # |L'U - b|^2 = U'HU + 2U'f + const
    a = core.amax
    ref = lsq_linear(Lc.T, b, bounds=(-a, a), method="bvls", tol=1e-14).x
    ref0 = np.array([ref[0], ref[core.N]])
    assert np.abs(ref).max() == pytest.approx(a, rel=1e-9)   # the limit is active
    np.testing.assert_allclose(u0, ref0, atol=1e-6 * amax)
    assert core.failures == 0


def test_first_move_is_the_rate_limited_qp_solution():
    """Rate limit active from the previous command: against scipy's trust-constr on the same QP."""
    from scipy.optimize import Bounds, LinearConstraint, minimize
    core = MpcCore(H, {**NOMINAL, "mpc_horizon": 5, "max_rate": 0.6})
    core.u_prev = np.array([0.02, -0.01])
    x0 = core.state(X_FAR)
    u0 = core.solve(x0)[:, 0]
    N, du = core.N, core.du
    idx = _free(core)
    Hf, f = core.Hc[np.ix_(idx, idx)], core.Fc[idx] @ x0
    D = np.zeros((2 * N, 2 * N))
    c = np.zeros(2 * N)
    for i in range(2):
        for k in range(N):
            D[i * N + k, i * N + k] = 1.0
            if k:
                D[i * N + k, i * N + k - 1] = -1.0
        c[i * N] = core.u_prev[i]
    scale = 1.0 / np.abs(Hf).max()
    res = minimize(lambda U: scale * (U @ Hf @ U + 2 * U @ f), np.zeros(2 * N),
                   jac=lambda U: scale * 2 * (Hf @ U + f), hess=lambda U: scale * 2 * Hf,
                   method="trust-constr", constraints=[LinearConstraint(D, c - du, c + du)],
                   bounds=Bounds(-core.amax, core.amax), options={"gtol": 1e-12, "xtol": 1e-14,
                                                                  "maxiter": 5000})
    ref0 = np.array([res.x[0], res.x[N]])
    assert np.abs(np.abs(ref0 - core.u_prev) - du).min() < 1e-4 * du  # the rate limit binds (interior point: ~1e-5)
    np.testing.assert_allclose(u0, ref0, atol=2e-4 * du)  # 2e-6 rad: trust-constr's accuracy
    assert np.all(np.abs(u0 - core.u_prev) <= du * (1 + 1e-9))


def test_slow_problem_gives_the_same_move():
    """python-control's problem as built (finite differences) reaches the same first move."""
    fast = MpcCore(H, {**NOMINAL, "mpc_horizon": 4, "max_angle": 0.05})
    slow = MpcCore(H, {**NOMINAL, "mpc_horizon": 4, "max_angle": 0.05, "mpc_fast": False})
    x0 = fast.state(X_FAR)
    np.testing.assert_allclose(slow.solve(x0)[:, 0], fast.solve(x0)[:, 0], atol=1e-4)


def test_never_clipped_in_a_closed_loop_run_where_the_limits_bind(fmu_dir):
    """On ``line`` with a tight angle limit (0.06 rad: the LQR clips against it) the MPC's
    commands touch the limit yet sat_angle stays 0 in every step, and the rate limit holds
    between steps."""
    from helixcosim.control.closedloop import closed_and_open_scenarios
    from helixcosim.cosim.master import run_scenario
    amax, rate = 0.06, 1.0
    cols = ["controller.u_yaw", "controller.u_pitch", "controller.sat_angle", "controller.active",
            "controller.mpc_failures", "controller.mpc_solve_time"]
    runs = {}
    for ctl in ("mpc", "lqr"):
        ov = {"controller.max_angle": amax}
        if ctl == "mpc":
            ov["controller.max_rate"] = rate
        sc, _ = closed_and_open_scenarios("line", ctl, 6.0, ov)
        s = sc["closed"]
        keep = [c for c in cols if ctl == "mpc" or "mpc" not in c]
        s = dataclasses.replace(s, outputs=dataclasses.replace(
            s.outputs, decimate=2, variables=tuple(dict.fromkeys(list(s.outputs.variables) + keep))))
        r = run_scenario(s, fmu_dir=fmu_dir, inprocess=True)
        assert r.complete, r.error
        runs[ctl] = r.columns
    c = runs["mpc"]
    assert runs["lqr"]["controller.sat_angle"][-1] > 0        # the limit binds for a classical controller
    assert np.all(c["controller.sat_angle"] == 0)               # ... and never needs the MPC clipped
    act = c["controller.active"] > 0
    yaw, pitch = c["controller.u_yaw"][act], c["controller.u_pitch"][act]  # line: heading 0
    assert max(np.abs(yaw).max(), np.abs(pitch).max()) >= amax * (1 - 1e-6)  # the limit is reached
    assert max(np.abs(yaw).max(), np.abs(pitch).max()) <= amax
    steps = np.abs(np.diff(np.column_stack([yaw, pitch]), axis=0))
    assert steps.max() <= rate * H * (1 + 1e-6)
    assert steps.max() >= rate * H * (1 - 1e-6)                  # the rate limit is reached too
    assert c["controller.mpc_failures"][-1] == 0
    assert c["controller.mpc_solve_time"][act].max() > 0


@pytest.mark.parametrize("name,value,msg", [
    ("mpc_horizon", 0, r"mpc_horizon = 0 must be an integer from 1 to 200"),
    ("mpc_horizon", 2.5, r"mpc_horizon = 2\.5 must be an integer"),
    ("max_rate", -1.0, r"max_rate = -1\.0 must be a finite number > 0"),
    ("r_u", float("inf"), r"r_u = inf must be a finite number > 0"),
    ("q_int", -1.0, r"q_int = -1\.0 must be a finite number >= 0"),
])
def test_bad_parameters_are_refused(name, value, msg):
    with pytest.raises(ControllerError, match=msg):
        MpcUnit("c").initialize({"dt": H, name: value}, 0.0)


def test_tangents_are_refused_naming_the_core():
    with pytest.raises(ControllerError, match="tangents need an LTI core system, and NonlinearIOSystem"):
        MpcUnit("c").initialize({"dt": H, "tan0_param": "p"}, 0.0)


def test_mpc_is_a_builtin_of_the_cli():
    from helixcosim.cli import make_parser
    from helixcosim.control.closedloop import controller_fmu
    assert controller_fmu("mpc") == "python:helixcosim.control.controllers:MpcUnit"
    sub = next(a for a in make_parser()._actions if hasattr(a, "choices") and isinstance(a.choices, dict))
    help_text = sub.choices["closed-loop"].format_help()
    assert "pid|lqr|mpc|module:attr" in help_text
    assert MpcUnit("c").values["kalman"] is True
