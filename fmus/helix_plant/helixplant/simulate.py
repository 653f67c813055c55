"""Fixed-step integration of the state and its sensitivities, and prescribed magnet motions.

The augmented system [x, S] (Eq. 18, Ṡ = A S + B) is integrated with the
classical fourth-order Runge–Kutta method on a fixed grid.  Integrating the
variational equations with the same scheme, at the same stage points, makes S
the exact derivative of the *discrete* solution with respect to λ, so it can be
checked against central differences of whole runs to round-off (test 6).

Within a communication step the magnet moves and spins at the velocities given
at the step start: p_m(τ) = p_m0 + v τ, M(τ) = exp(τ[Ω]x) M0; the derivatives of
the magnet state with respect to the actuator parameters follow the same law.
For uniform motion the result therefore does not depend on the communication
step (as long as ``max_step`` divides it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .magnet import left_jacobian_so3, rotation_matrix_axis_angle
from . import kernels as K
from .model import ACTUATOR_PARAMS, ITH, PLANT_PARAMS, SENS_PARAMS, PlantModel, cross

__all__ = ["MagnetState", "PlantIntegrator", "axial_magnet", "radial_magnet", "simulate"]

NQ = len(ACTUATOR_PARAMS)


@dataclass
class MagnetState:
    """The actuator magnet at one instant, with its derivatives w.r.t. (f, p, moment).

    Attributes
    ----------
    pos, vel : ndarray, shape (3,)
        Position [m] (absolute, or offset from the robot in position_mode 1) and velocity [m/s].
    moment : ndarray, shape (3,)
        Dipole moment vector [A m^2].
    spin : ndarray, shape (3,)
        Spin angular velocity [rad/s].
    d_pos, d_vel, d_moment, d_spin : ndarray, shape (3, 3)
        Column q: derivative w.r.t. ACTUATOR_PARAMS[q] (f [Hz], p [m], moment [A m^2]).
    """

    pos: np.ndarray
    vel: np.ndarray
    moment: np.ndarray
    spin: np.ndarray
    d_pos: np.ndarray = field(default_factory=lambda: np.zeros((3, NQ)))
    d_vel: np.ndarray = field(default_factory=lambda: np.zeros((3, NQ)))
    d_moment: np.ndarray = field(default_factory=lambda: np.zeros((3, NQ)))
    d_spin: np.ndarray = field(default_factory=lambda: np.zeros((3, NQ)))

    # kept in Python: the C kernel applies the same law within a step (magnet_at in
    # csrc/helixplant_kernels.c), but that function is internal to hp_advance, not exported; the
    # rotation and its Jacobian are the kernel's own (hp_rodrigues, hp_left_jacobian)
    def advanced(self, tau: float, derivatives: bool = True) -> "MagnetState":
        """The magnet after moving and spinning uniformly for ``tau`` seconds (with
        ``derivatives=False`` the derivative fields are left at zero)."""
        phi = self.spin * tau
        Rot = rotation_matrix_axis_angle(phi)
        M = Rot @ self.moment
        if not derivatives:
            return MagnetState(self.pos + self.vel * tau, self.vel, M, self.spin)
        dM = Rot @ self.d_moment
        if tau != 0.0:
            dM = dM - tau * (K.skew(M) @ left_jacobian_so3(phi) @ self.d_spin)
        return MagnetState(self.pos + self.vel * tau, self.vel.copy(), M, self.spin.copy(),
                           self.d_pos + tau * self.d_vel, self.d_vel.copy(), dM, self.d_spin.copy())



def axial_magnet(f: float, p: float, moment: float, robot_x0: float = 0.0, speed: float = 0.0,
                 sense: float = 1.0, offset_mode: bool = False) -> MagnetState:
    """A magnet in the axial position: on the robot's line (x axis) at distance ``p`` behind it,
    spinning about x at ``f`` Hz (sense ±1), moment ⊥ x.  The field at the robot then rotates
    about x with uniform magnitude μ0 moment / (4π p³).
    """
    w = 2 * np.pi * f * sense
    pos = np.array([-p, 0.0, 0.0]) if offset_mode else np.array([robot_x0 - p, 0.0, 0.0])
    st = MagnetState(pos, np.array([speed, 0.0, 0.0]), np.array([0.0, moment, 0.0]),
                     np.array([w, 0.0, 0.0]))
    st.d_pos[:, 1] = [-1.0, 0.0, 0.0]
    st.d_moment[:, 2] = [0.0, 1.0, 0.0]
    st.d_spin[:, 0] = [2 * np.pi * sense, 0.0, 0.0]
    return st


def radial_magnet(f: float, p: float, moment: float, robot_x0: float = 0.0, speed: float = 0.0,
                  sense: float = 1.0, offset_mode: bool = True, height: tuple[float, float] = (0.0, 0.0)
                  ) -> MagnetState:
    """A magnet in the radial position: at distance ``p`` above the robot's line (along +z),
    spinning about x at ``f`` Hz, moment ⊥ x.  With ``offset_mode`` the position is the offset
    from the robot (ideal radial control, position_mode 1); otherwise it starts above
    ``robot_x0`` and travels along x at ``speed``.
    """
    w = 2 * np.pi * f * sense
    if offset_mode:
        pos = np.array([0.0, height[0], p + height[1]])
    else:
        pos = np.array([robot_x0, height[0], p + height[1]])
    st = MagnetState(pos, np.array([0.0 if offset_mode else speed, 0.0, 0.0]),
                     np.array([0.0, moment, 0.0]), np.array([w, 0.0, 0.0]))
    st.d_pos[:, 1] = [0.0, 0.0, 1.0]
    st.d_moment[:, 2] = [0.0, 1.0, 0.0]
    st.d_spin[:, 0] = [2 * np.pi * sense, 0.0, 0.0]
    return st


class PlantIntegrator:
    """The plant's state and sensitivities, advanced by fixed-step RK4.

    Parameters
    ----------
    model : PlantModel
    x0 : array_like, shape (6,)
        Initial state; S(t0) = 0 (Eq. 15).
    active : sequence of str
        The parameters of :data:`SENS_PARAMS` whose sensitivities are integrated.
    """

    def __init__(self, model: PlantModel, x0, active=()):
        unknown = [a for a in active if a not in SENS_PARAMS]
        if unknown:
            raise ValueError(f"unknown sensitivity parameter {unknown[0]!r}; known: {SENS_PARAMS}")
        self.model = model
        self.x = np.array(x0, float)
        if self.x.shape != (6,) or not np.all(np.isfinite(self.x)):
            raise ValueError(f"initial state x0 = {x0!r} must be 6 finite numbers")
        self.active = tuple(active)
        self.S = np.zeros((6, len(self.active)))
        self._act_cols = [(i, ACTUATOR_PARAMS.index(a)) for i, a in enumerate(self.active)
                          if a in ACTUATOR_PARAMS]
        self._plant_cols = [(i, ITH + PLANT_PARAMS.index(a)) for i, a in enumerate(self.active)
                            if a in PLANT_PARAMS]
        ints = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
        self._sens = K.SensIndex((ints([q for _, q in self._act_cols]), ints([i for i, _ in self._act_cols]),
                                  ints([c for _, c in self._plant_cols]), ints([i for i, _ in self._plant_cols])))
        self.n_rhs = 0

    def advance(self, h: float, mag: MagnetState, n: int | None = None) -> None:
        """Advance by ``h`` seconds with the magnet at ``mag`` at the step start.

        ``n`` RK4 substeps (default ``ceil(h / max_step)``) run in the compiled kernel
        :func:`helixplant.kernels.advance`; on failure the state stays as it was."""
        if n is None:
            n = max(1, math.ceil(h / self.model.params.max_step - 1e-9))
        x, S = self.x.copy(), np.ascontiguousarray(self.S.copy())
        c = np.ascontiguousarray
        status, done = K.advance(x, S, n, h / n, c(mag.pos, float), c(mag.vel, float),
                                 c(mag.moment, float), c(mag.spin, float), c(mag.d_pos, float),
                                 c(mag.d_vel, float), c(mag.d_moment, float), c(mag.d_spin, float),
                                 self._sens, self.model.arrays)
        self.n_rhs += 4 * (done + (status != K.OK))
        if status != K.OK:
            self.model.raise_status(status, x, mag.pos)
        self.x, self.S = x, S

    def outputs(self, mag: MagnetState) -> dict:
        """Diagnostics at the current state with the magnet at ``mag``."""
        g, _, info = self.model.rhs(self.x, mag.pos, mag.moment, mag.spin, aux=True)
        m = self.model
        pabs = mag.pos + self.x[:3] if m.params.position_mode == 1 else mag.pos
        dvel = info["head_velocity"] - (mag.vel + (info["U"] if m.params.position_mode == 1 else 0.0))
        B = info["B"]
        Bdot = info["dB_dd"] @ dvel + info["dB_dM"] @ cross(mag.spin, mag.moment)
        BB = float(B @ B)
        # the field vector's angular velocity; none without a field (a zero-moment magnet)
        field_rate = cross(B, Bdot) / BB if BB > 0.0 else np.zeros(3)
        info.update(xdot=g, field_rate=field_rate, spin_rate=float(info["omega"] @ info["axis"]),
                    magnet_abs=pabs)
        return info


def simulate(model: PlantModel, x0, magnet: MagnetState, t_end: float, h: float,
             active=(), record_every: int = 1) -> dict:
    """Integrate from 0 to ``t_end`` in communication steps ``h`` with a uniformly moving magnet.

    Returns
    -------
    dict with ``t`` (n,), ``x`` (n, 6), ``S`` (n, 6, k), ``omega`` (n, 3), ``field_rate`` (n, 3),
    ``spin_rate`` (n,), ``n_rhs``.
    """
    n_steps = int(round(t_end / h))
    if n_steps <= 0 or abs(n_steps * h - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"t_end = {t_end!r} must be a positive whole multiple of h = {h!r}")
    integ = PlantIntegrator(model, x0, active)
    ts, xs, Ss, om, fr, sr = [], [], [], [], [], []

    def rec(k):
        mag = magnet.advanced(k * h)
        out = integ.outputs(mag)
        ts.append(k * h)
        xs.append(integ.x.copy())
        Ss.append(integ.S.copy())
        om.append(out["omega"])
        fr.append(out["field_rate"])
        sr.append(out["spin_rate"])

    rec(0)
    for k in range(n_steps):
        integ.advance(h, magnet.advanced(k * h))
        if (k + 1) % record_every == 0 or k + 1 == n_steps:
            rec(k + 1)
    return {"t": np.array(ts), "x": np.array(xs), "S": np.array(Ss), "omega": np.array(om),
            "field_rate": np.array(fr), "spin_rate": np.array(sr), "n_rhs": integ.n_rhs,
            "active": integ.active}
