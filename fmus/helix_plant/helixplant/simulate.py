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

Tangent directions (``fmus/TANGENTS.md``, issue 17): :data:`N_TAN` further columns T_k of the
same augmented system, T_k' = A T_k + J_u u_k(t) + J_θ e_θ, each an actuator-type column whose
magnet derivatives are the direction's input tangents u_k (moved within the step like the
magnet) plus, when the direction is one of :data:`TANGENT_SEEDS`, that parameter's θ column.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .magnet import left_jacobian_so3, rotation_matrix_axis_angle
from . import kernels as K
from .model import ACTUATOR_PARAMS, ITH, PLANT_PARAMS, SENS_PARAMS, PlantModel, cross

__all__ = ["MagnetState", "PlantIntegrator", "axial_magnet", "radial_magnet", "simulate", "N_TAN",
           "TANGENT_SEEDS", "MAGNET_INPUTS", "tangent_magnet", "tangent_problems"]

NQ = len(ACTUATOR_PARAMS)
#: number of tangent directions (a build constant, ``fmus/TANGENTS.md``)
N_TAN = 4
#: the plant parameters a tangent direction may be (the kernel's θ)
TANGENT_SEEDS = PLANT_PARAMS
#: the magnet inputs in the order of a direction's input tangents (``tan{k}_magnet_<name>``)
MAGNET_INPUTS = ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")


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


def tangent_magnet(mag: MagnetState, d) -> MagnetState:
    """``mag`` with the derivative columns of the :data:`N_TAN` tangent directions: ``d`` is
    (N_TAN, 12), row k = d(magnet input)/dλ_k in :data:`MAGNET_INPUTS` order (position, velocity,
    moment, spin).  :meth:`MagnetState.advanced` moves these columns like any other."""
    d = np.asarray(d, dtype=float)
    if d.shape != (N_TAN, 12):
        raise ValueError(f"the input tangents must have shape ({N_TAN}, 12), not {d.shape}")
    return MagnetState(mag.pos, mag.vel, mag.moment, mag.spin, d[:, 0:3].T.copy(),
                       d[:, 3:6].T.copy(), d[:, 6:9].T.copy(), d[:, 9:12].T.copy())


def tangent_problems(names, all_reals=()) -> list[str]:
    """Problems with the directions' ``tan{k}_param`` values (empty when all are valid): each
    must be ``""`` or one of :data:`TANGENT_SEEDS`; ``all_reals`` (the FMU's other Real
    parameters) only sharpen the message."""
    out = []
    allowed = ", ".join(TANGENT_SEEDS)
    for k, name in enumerate(names):
        if not isinstance(name, str):
            out.append(f"tan{k}_param = {name!r} must be a string")
        elif name == "" or name in TANGENT_SEEDS:
            continue
        elif name in all_reals:
            out.append(f"tan{k}_param = {name!r} is a Real parameter of the HelixPlant the plant "
                       f"does not differentiate with respect to: expected empty or one of {allowed}")
        else:
            out.append(f"tan{k}_param = {name!r} is not a Real parameter of the HelixPlant: "
                       f"expected empty or one of {allowed}")
    return out


class PlantIntegrator:
    """The plant's state and sensitivities, advanced by fixed-step RK4.

    Parameters
    ----------
    model : PlantModel
    x0 : array_like, shape (6,)
        Initial state; S(t0) = 0 (Eq. 15).
    active : sequence of str
        The parameters of :data:`SENS_PARAMS` whose sensitivities are integrated.
    tangent_params : sequence of :data:`N_TAN` str
        Per tangent direction: the plant parameter (one of :data:`TANGENT_SEEDS`) it is, or
        ``""`` (it reaches the plant only through the input tangents).  The state tangents are
        ``T`` (6, N_TAN), zero at t0.
    """

    def __init__(self, model: PlantModel, x0, active=(), tangent_params=("",) * N_TAN):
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
        self.tangent_params = tuple(tangent_params)
        if len(self.tangent_params) != N_TAN:
            raise ValueError(f"tangent_params must name {N_TAN} directions, got "
                             f"{len(self.tangent_params)}")
        problems = tangent_problems(self.tangent_params)
        if problems:
            raise ValueError("; ".join(problems))
        #: per direction, the z column of its seed (None: no seed)
        self._tan_seed = tuple(ITH + PLANT_PARAMS.index(p) if p else None
                               for p in self.tangent_params)
        self.T = np.zeros((6, N_TAN))
        self._tan_sens: dict[tuple[int, ...], K.SensIndex] = {}

    def _tangent_sens(self, dirs: tuple[int, ...]) -> K.SensIndex:
        """The kernel's column index with the tangent directions ``dirs`` appended: direction
        dirs[j] is S column len(active) + j, magnet-derivative column NQ + j, and its seed's θ
        column if it has one."""
        sens = self._tan_sens.get(dirs)
        if sens is None:
            k0 = len(self.active)
            ints = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
            act = self._act_cols + [(k0 + j, NQ + j) for j in range(len(dirs))]
            pl = self._plant_cols + [(k0 + j, self._tan_seed[d]) for j, d in enumerate(dirs)
                                     if self._tan_seed[d] is not None]
            sens = K.SensIndex((ints([q for _, q in act]), ints([i for i, _ in act]),
                                ints([c for _, c in pl]), ints([i for i, _ in pl])))
            self._tan_sens[dirs] = sens
        return sens

    def active_directions(self, tan: MagnetState | None) -> tuple[int, ...]:
        """The directions whose columns must be integrated: seeded, with a non-zero input tangent
        or a non-zero state tangent (the others stay exactly zero)."""
        out = []
        for d in range(N_TAN):
            if (self._tan_seed[d] is not None or np.any(self.T[:, d] != 0.0)
                    or (tan is not None and (np.any(tan.d_pos[:, d] != 0.0) or np.any(tan.d_vel[:, d] != 0.0)
                                             or np.any(tan.d_moment[:, d] != 0.0)
                                             or np.any(tan.d_spin[:, d] != 0.0)))):
                out.append(d)
        return tuple(out)

    def advance(self, h: float, mag: MagnetState, n: int | None = None,
                tan: MagnetState | None = None) -> None:
        """Advance by ``h`` seconds with the magnet at ``mag`` at the step start.

        ``tan``: the tangent directions' magnet derivatives at the step start (d_* of shape
        (3, N_TAN), see :func:`tangent_magnet`; None: all zero).  ``n`` RK4 substeps (default
        ``ceil(h / max_step)``) run in the compiled kernel :func:`helixplant.kernels.advance`;
        on failure the state stays as it was."""
        if n is None:
            n = max(1, math.ceil(h / self.model.params.max_step - 1e-9))
        dirs = self.active_directions(tan)
        c = np.ascontiguousarray
        x = self.x.copy()
        D = (mag.d_pos, mag.d_vel, mag.d_moment, mag.d_spin)
        if dirs:
            k0 = len(self.active)
            S = c(np.hstack([self.S, self.T[:, dirs]]))
            cols = list(dirs)
            if tan is None:
                D = tuple(np.hstack([a, np.zeros((3, len(dirs)))]) for a in D)
            else:
                D = tuple(np.hstack([a, b[:, cols]]) for a, b in
                          zip(D, (tan.d_pos, tan.d_vel, tan.d_moment, tan.d_spin)))
            sens = self._tangent_sens(dirs)
        else:
            S = c(self.S.copy())
            sens = self._sens
        status, done = K.advance(x, S, n, h / n, c(mag.pos, float), c(mag.vel, float),
                                 c(mag.moment, float), c(mag.spin, float),
                                 *(c(a, float) for a in D), sens, self.model.arrays)
        self.n_rhs += 4 * (done + (status != K.OK))
        if status != K.OK:
            self.model.raise_status(status, x, mag.pos)
        if dirs:
            T = self.T.copy()
            T[:, dirs] = S[:, k0:]
            self.x, self.S, self.T = x, c(S[:, :k0]), T
        else:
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
