"""Model-predictive steering with python-control's optimal-control module.

:class:`MpcCore` is a receding-horizon controller on the linearised DISCRETE model at the
camera period ``dt`` [s] (:func:`helixcosim.control.linearise.linearise`, sampled with ZOH), run by the
built-in :class:`helixcosim.control.controllers.MpcUnit` as its core system (inputs e_y [m], e_z [m], beta
[rad], gamma_err [rad]; outputs the field-axis angles yaw, pitch [rad] about the path's
heading).  Its prediction model has 10 states:

    (y, z, beta, gamma, psi_a, theta_a)   the linearised plant + actuator lag (axis_tau)
    (xi_y, xi_z)                          integrals of y, z [m s] (servo action: offset-free
                                          against the field axis's misalignment)
    (u_prev_yaw, u_prev_pitch)            the previous command [rad] (for the rate limit)

At each step the measured (or filtered: the unit turns the Kalman filter on by default) four
signals and the core's own replicas of the actuator lag, integrals and last command form the
initial state, and ``control.optimal.OptimalControlProblem`` minimises over the horizon of
``N`` steps

    sum_k (x_k' Q x_k + u_k' R u_k) dt + x_N' P x_N

(Q, R the LQR servo's weights of :func:`helixcosim.control.design.lqr_controller`, P the
discrete Riccati solution of the same problem: the infinite-horizon cost-to-go, so a short
horizon is stable) subject to, at every point of the horizon,

    |u_k| <= max_angle                         (the controller unit's clip: never reached)
    |u_k - u_{k-1}| <= max_rate dt             (a rate limit on the commanded angles)

Only the first move is applied (receding horizon), and the plan shifted by one step is the next
solve's initial guess (warm start).

Two solver set-ups, both through ``OptimalControlProblem.compute_trajectory`` (its shooting
simulation of the discrete model, its cost, scipy's SLSQP):

* ``fast = True`` (default): the cost's exact gradient is handed to the optimiser
  (``minimize_kwargs = {"jac": ...}``, from the condensed quadratic form of the same cost) and
  the constraints, which python-control turns into nonlinear constraints evaluated by
  simulation with finite-difference Jacobians, are given as the equivalent linear constraints on
  the input sequence (the same feasible set; the angle limit as bounds);
* ``fast = False``: python-control's problem as built (gradient and constraint Jacobians by
  finite differences, each a simulation).  Measured in ``benchmarks/bench_controllers.py``.

The commands are kept inside the limits by a margin of 1e-9 rad times max_angle (the clip of the
unit counts anything above ``max_angle``).

Each solve runs with the BLAS limited to one thread (threadpoolctl, restored after): SLSQP's
tiny linear algebra (18 variables) is 5-10 times slower with OpenBLAS's thread pool on this
2-core machine when it is loaded (measured: 120 ms against 12-22 ms a solve).
"""
from __future__ import annotations

import contextlib
import math
import time
from typing import Any, Mapping

import numpy as np

from helixcosim.control.linearise import ActuatorSettings, linearise
from helixcosim.control.refpath import ControllerError

__all__ = ["PARAMS", "mpc_model", "condensed", "MpcCore", "one_blas_thread"]

#: the MPC unit's own parameters (default, FMI type, description)
PARAMS: dict[str, tuple[Any, str, str]] = {
    "mpc_horizon": (8, "Integer", "prediction horizon [camera periods] (1 .. 200)"),
    "max_rate": (2.0, "Real", "limit of the commanded angles' rate of change |du/dt| [rad/s]"),
    "mpc_fast": (True, "Boolean", "exact cost gradient and linear constraints for the optimiser (false: "
                       "python-control's problem as built, finite differences through simulations)"),
    "design_eta1": (5.0, "Real", "viscosity the MPC's model is linearised at [Pa s]"),
    "design_f": (2.0, "Real", "field frequency the MPC's model is linearised at [Hz]"),
    "q_pos": (1.0 / 0.0005 ** 2, "Real", "weight of y, z in the cost [1/m^2]"),
    "q_int": (0.02 / 0.0005 ** 2, "Real", "weight of the integrals of y, z [1/(m^2 s^2)]"),
    "q_ang": (1.0 / 0.2 ** 2, "Real", "weight of beta, gamma [1/rad^2]"),
    "r_u": (1.0 / 0.1 ** 2, "Real", "weight of the commanded angles [1/rad^2]"),
}


_BLAS = None


@contextlib.contextmanager
def one_blas_thread():
    """Run the block with the BLAS libraries loaded in this process on one thread (restored
    after), with threadpoolctl; its controller is made at the first solve, once numpy's and
    scipy's BLAS are both loaded."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController
        _BLAS = ThreadpoolController()
    with _BLAS.limit(limits=1, user_api="blas"):
        yield


def mpc_model(sysd) -> tuple[np.ndarray, np.ndarray]:
    """The 10-state prediction model (see the module docstring) from the sampled linearised
    model ``sysd`` (6 states, 2 inputs, dt [s]): x+ = A x + B u."""
    A0, B0 = np.asarray(sysd.A, float), np.asarray(sysd.B, float)
    dt = float(sysd.dt)
    A = np.zeros((10, 10))
    B = np.zeros((10, 2))
    A[:6, :6], B[:6] = A0, B0
    A[6:8, 6:8] = np.eye(2)
    A[6, 0] = A[7, 1] = dt
    B[8:10] = np.eye(2)
    return A, B


def condensed(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, P: np.ndarray, N: int):
    """The cost of the horizon as a quadratic form in the stacked inputs.

    With U the inputs u_0 .. u_N stacked input-major (all yaw moves, then all pitch: the order
    of ``OptimalControlProblem``'s decision vector; u_N only enters the rate limit),
    cost(U) = U' Hc U + 2 U' Fc x0 + x0' Gc x0 for
    sum_{k<N} (x_k' Q x_k + u_k' R u_k) + x_N' P x_N.

    Returns
    -------
    Hc, Fc, Gc : ndarray
    """
    n, m = B.shape
    # x_k = Phi_k x0 + sum_{j<k} A^{k-1-j} B u_j
    Phi = [np.eye(n)]
    for _ in range(N):
        Phi.append(A @ Phi[-1])
    nu = m * (N + 1)

    def col(i, k):  # column of U: input i at time k (input-major)
        return i * (N + 1) + k

    Gam = [np.zeros((n, nu)) for _ in range(N + 1)]
    for k in range(1, N + 1):
        for j in range(k):
            blk = Phi[k - 1 - j] @ B
            for i in range(m):
                Gam[k][:, col(i, j)] = blk[:, i]
    Hc = np.zeros((nu, nu))
    Fc = np.zeros((nu, n))
    Gc = np.zeros((n, n))
    for k in range(N + 1):
        W = Q if k < N else P
        Hc += Gam[k].T @ W @ Gam[k]
        Fc += Gam[k].T @ W @ Phi[k]
        Gc += Phi[k].T @ W @ Phi[k]
    for k in range(N):
        for i in range(m):
            for i2 in range(m):
                Hc[col(i, k), col(i2, k)] += R[i, i2]
    return Hc, Fc, Gc


def _check(values: Mapping[str, Any]) -> None:
    N = values["mpc_horizon"]
    if not (isinstance(N, (int, np.integer)) and not isinstance(N, bool) and 1 <= N <= 200):
        raise ControllerError(f"mpc_horizon = {N!r} must be an integer from 1 to 200 [camera periods]")
    for k in ("max_rate", "design_eta1", "design_f", "q_pos", "q_ang", "r_u", "max_angle", "dt"):
        v = values[k]
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
            raise ControllerError(f"{k} = {v!r} must be a finite number > 0")
    v = values["q_int"]
    if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0):
        raise ControllerError(f"q_int = {v!r} must be a finite number >= 0 [1/(m^2 s^2)]")


class MpcCore:
    """The receding-horizon controller (see the module docstring).

    Parameters
    ----------
    dt : float
        Camera period [s].
    values : mapping
        The unit's parameter values (:data:`PARAMS`, ``max_angle`` [rad], ``p`` [m]).

    Raises
    ------
    ControllerError
        A parameter out of range, naming it and its value.
    """

    def __init__(self, dt: float, values: Mapping[str, Any]):
        import control as ct
        import control.optimal as opt
        from scipy.optimize import Bounds, LinearConstraint
        v = dict(values)
        v["dt"] = dt
        _check(v)
        self.dt = dt
        self.N = N = int(v["mpc_horizon"])
        self.amax = float(v["max_angle"]) * (1.0 - 1e-9)
        self.du = float(v["max_rate"]) * dt
        self.fast = bool(v["mpc_fast"])
        #: False: output zeros without solving (the unit's open-loop twin, closed_loop = false)
        self.enabled = bool(v.get("closed_loop", True))
        act = ActuatorSettings(f=float(v["design_f"]), p=float(v["p"]))
        sysd = ct.sample_system(linearise(eta1=float(v["design_eta1"]), actuator=act), dt, method="zoh")
        self.A, self.B = A, B = mpc_model(sysd)
        qp, qa, qi, r = (float(v[k]) for k in ("q_pos", "q_ang", "q_int", "r_u"))
        self.Q = Q = np.diag([qp, qp, qa, qa, 0.0, 0.0, qi, qi, 0.0, 0.0]) * dt
        self.R = R = np.eye(2) * r * dt
        # terminal cost: the infinite-horizon cost-to-go of the same problem (u_prev left out)
        P8 = np.asarray(ct.dare(A[:8, :8], B[:8], Q[:8, :8], R)[0], float)
        self.P = P = np.zeros((10, 10))
        P[:8, :8] = P8
        # the actuator-lag replica (its ZOH step) [rad]
        self.Aa, self.Ba = A[4:6, 4:6].copy(), B[4:6].copy()
        self.sys = sys = ct.ss(A, B, np.eye(10), np.zeros((10, 2)), dt=dt, name="mpc_model",
                               inputs=["yaw", "pitch"])
        timepts = np.arange(N + 1) * dt
        # the problem, as python-control states it
        rate = np.zeros((2, 12))
        rate[:, 10:12] = np.eye(2)
        rate[:, 8:10] = -np.eye(2)
        cons = [opt.input_range_constraint(sys, [-self.amax] * 2, [self.amax] * 2),
                LinearConstraint(rate, [-self.du] * 2, [self.du] * 2)]
        cost = opt.quadratic_cost(sys, Q, R)
        term = opt.quadratic_cost(sys, P, None)
        self.Hc, self.Fc, _ = condensed(A, B, Q, R, P, N)
        kw: dict[str, Any] = {"minimize_method": "SLSQP"}
        if self.fast:
            Hc, Fc = self.Hc, self.Fc
            kw["minimize_kwargs"] = {"jac": lambda U: 2.0 * (Hc @ U + Fc @ self.ocp.x),
                                     "bounds": Bounds(-self.amax * np.ones(2 * (N + 1)),
                                                      self.amax * np.ones(2 * (N + 1)))}
            kw["minimize_options"] = {"ftol": 1e-12, "maxiter": 200}
        else:
            kw["minimize_options"] = {"maxiter": 200}
        self.ocp = opt.OptimalControlProblem(sys, timepts, cost, trajectory_constraints=cons,
                                             terminal_cost=term, **kw)
        # the rate limit on the input sequence: D U - [u_prev; 0...] in [-du, du]
        Dm = np.zeros((2 * (N + 1), 2 * (N + 1)))
        for i in range(2):
            for k in range(N + 1):
                Dm[i * (N + 1) + k, i * (N + 1) + k] = 1.0
                if k:
                    Dm[i * (N + 1) + k, i * (N + 1) + k - 1] = -1.0
        self._Dm = Dm
        self._LinearConstraint = LinearConstraint
        self.reset()

    def reset(self) -> None:
        """Back to rest: integrals, lag replica and last command 0, no plan."""
        self.xi = np.zeros(2)
        self.a = np.zeros(2)
        self.u_prev = np.zeros(2)
        self.plan = np.zeros(2 * (self.N + 1))
        self.solve_time: float | None = None  # wall time of the last solve [s]
        self.failures = 0

    def state(self, signals: np.ndarray) -> np.ndarray:
        """The prediction model's initial state from (e_y, e_z, beta, gamma_err)."""
        return np.concatenate([np.asarray(signals, float), self.a, self.xi, self.u_prev])

    def _linear_constraints(self):
        N = self.N
        c = np.zeros(2 * (N + 1))
        c[0], c[N + 1] = self.u_prev
        return [self._LinearConstraint(self._Dm, c - self.du, c + self.du)]

    def solve(self, x0: np.ndarray) -> np.ndarray:
        """The optimal input sequence (2, N + 1) [rad] from ``x0``, warm-started from the last
        plan shifted; a failed solve keeps the shifted plan made feasible (and counts)."""
        N = self.N
        guess = self.plan.reshape(2, N + 1)
        guess = np.hstack([guess[:, 1:], guess[:, -1:]])
        if self.fast:
            self.ocp.constraints = self._linear_constraints()
        t0 = time.perf_counter()
        with one_blas_thread():
            res = self.ocp.compute_trajectory(x0, initial_guess=guess, print_summary=False)
        self.solve_time = time.perf_counter() - t0
        U = np.asarray(res.inputs, float).reshape(2, N + 1)
        ok = bool(res.success) and np.all(np.isfinite(U))
        if ok:
            # within the limits up to the optimiser's tolerance: project (a few 1e-12 rad at most)
            Uc = np.clip(U, -self.amax, self.amax)
            first = self.u_prev + np.clip(Uc[:, 0] - self.u_prev, -self.du, self.du)
            ok = np.abs(first - U[:, 0]).max() < 1e-6 * max(self.du, 1e-12)
            Uc[:, 0] = first
            U = Uc
        if not ok:
            self.failures += 1
            U = guess.copy()
            U[:, 0] = self.u_prev + np.clip(U[:, 0] - self.u_prev, -self.du, self.du)
            U = np.clip(U, -self.amax, self.amax)
        self.plan = U.reshape(-1)
        return U

    def step(self, signals: np.ndarray) -> np.ndarray:
        """One controller step: solve from the signals, advance the replicas, return the first
        move (yaw, pitch) [rad]."""
        x0 = self.state(signals)
        u = self.solve(x0)[:, 0].copy()
        self.xi = self.xi + self.dt * x0[:2]
        self.a = self.Aa @ self.a + self.Ba @ u
        self.u_prev = u
        return u

    def iosystem(self):
        """The controller as a discrete ``control.NonlinearIOSystem`` (inputs e_y, e_z, beta,
        gamma_err; outputs yaw, pitch; no python-control states: its memory lives here)."""
        import control as ct
        core = self
        cache: dict[str, Any] = {}

        def out(t, x, u, params=None):
            if not core.enabled:   # open loop: the unit holds the feed-forward, nothing to solve
                return np.zeros(2)
            key = (float(t), tuple(np.asarray(u, float)))
            if cache.get("key") != key:
                cache["key"], cache["u"] = key, core.step(np.asarray(u, float))
            return cache["u"]

        return ct.nlsys(None, out, dt=self.dt, inputs=["e_y", "e_z", "beta", "gamma_err"],
                        outputs=["yaw", "pitch"], name="mpc")
