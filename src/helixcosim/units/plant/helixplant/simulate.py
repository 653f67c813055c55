"""Integration of the state and its tangents, and prescribed magnet motions.

The augmented system [x, T] (Eq. 18, Ṫ = A T + B) is integrated with the
classical fourth-order Runge–Kutta method.  Integrating the variational equations
with the same scheme, at the same stage points, makes each tangent column the exact
derivative of the *discrete* solution with respect to its parameter λ_k, so it can be
checked against central differences of whole runs to round-off (test 6).

Within a communication step the magnet moves and spins at the velocities given
at the step start: p_m(τ) = p_m0 + v τ, M(τ) = exp(τ[Ω]x) M0; the derivatives of
the magnet state (its tangent columns) follow the same law.
For uniform motion the result therefore does not depend on the communication
step (as long as ``max_step`` divides it).

Tangent directions (``units/TANGENTS.md``): the columns T_k of the augmented system,
T_k' = A T_k + J_u u_k(t) + J_θ e_θ, whose magnet derivatives u_k are the magnet's tangent
column k (:class:`MagnetState`, moved within the step like the magnet) plus, when the direction
is seeded by one of :data:`TANGENT_SEEDS`, that parameter's θ column.  The number of directions
is the caller's (the FMU's is the glue's ``tangents.N_TAN``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .magnet import left_jacobian_so3, rotation_matrix_axis_angle
from . import kernels as K
from .model import ACTUATOR_PARAMS, ITH, PLANT_PARAMS, SENS_PARAMS, PlantModel, cross

__all__ = ["MagnetState", "PlantIntegrator", "axial_magnet", "radial_magnet", "simulate", "seeded_magnet",
           "TANGENT_SEEDS", "MAGNET_INPUTS", "tangent_magnet", "ToleranceError"]

NQ = len(ACTUATOR_PARAMS)
#: the plant parameters a tangent direction may be (the kernel's θ)
TANGENT_SEEDS = PLANT_PARAMS
#: the magnet inputs in the order of a direction's input tangents (``tan{k}_magnet_<name>``)
MAGNET_INPUTS = ("x", "y", "z", "vx", "vy", "vz", "mx", "my", "mz", "wx", "wy", "wz")
#: the derivative columns of a magnet without tangents: shape (3, 0), one array shared by all
#: (it has no element to change; read only besides)
NO_COLUMNS = np.zeros((3, 0))
NO_COLUMNS.flags.writeable = False


class ToleranceError(ArithmeticError):
    """An error-controlled step could not meet its tolerance within ``max_substeps``; ``info``
    is the kernel's :class:`~helixplant.kernels.StepInfo` (time into the step, estimate, distance)."""

    def __init__(self, message: str, info):
        super().__init__(message)
        self.info = info


@dataclass
class MagnetState:
    """The actuator magnet at one instant, with its tangents (one column per direction).

    Attributes
    ----------
    pos, vel : ndarray, shape (3,)
        Position [m] (absolute, or offset from the robot in position_mode 1) and velocity [m/s].
    moment : ndarray, shape (3,)
        Dipole moment vector [A m^2].
    spin : ndarray, shape (3,)
        Spin angular velocity [rad/s].
    d_pos, d_vel, d_moment, d_spin : ndarray, shape (3, k)
        Column j: the derivative along tangent direction j (none by default; the prescribed
        motions below give three, along ACTUATOR_PARAMS: f [Hz], p [m], moment [A m^2]).
    """

    pos: np.ndarray
    vel: np.ndarray
    moment: np.ndarray
    spin: np.ndarray
    d_pos: np.ndarray = field(default_factory=lambda: NO_COLUMNS)
    d_vel: np.ndarray = field(default_factory=lambda: NO_COLUMNS)
    d_moment: np.ndarray = field(default_factory=lambda: NO_COLUMNS)
    d_spin: np.ndarray = field(default_factory=lambda: NO_COLUMNS)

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
                     np.array([w, 0.0, 0.0]), *(np.zeros((3, NQ)) for _ in range(4)))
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
                     np.array([0.0, moment, 0.0]), np.array([w, 0.0, 0.0]),
                     *(np.zeros((3, NQ)) for _ in range(4)))
    st.d_pos[:, 1] = [0.0, 0.0, 1.0]
    st.d_moment[:, 2] = [0.0, 1.0, 0.0]
    st.d_spin[:, 0] = [2 * np.pi * sense, 0.0, 0.0]
    return st


def tangent_magnet(mag: MagnetState, d) -> MagnetState:
    """``mag`` with the tangent columns ``d``: shape (k, 12), row j = d(magnet input)/dλ_j in
    :data:`MAGNET_INPUTS` order (position, velocity, moment, spin).  :meth:`MagnetState.advanced`
    moves these columns like the magnet."""
    d = np.asarray(d, dtype=float)
    if d.ndim != 2 or d.shape[1] != 12:
        raise ValueError(f"the input tangents must have shape (k, 12), not {d.shape}")
    return MagnetState(mag.pos, mag.vel, mag.moment, mag.spin, d[:, 0:3].T.copy(),
                       d[:, 3:6].T.copy(), d[:, 6:9].T.copy(), d[:, 9:12].T.copy())


class PlantIntegrator:
    """The plant's state and its tangents, advanced by RK4.

    Parameters
    ----------
    model : PlantModel
    x0 : array_like, shape (6,)
        Initial state; T(t0) = 0 (Eq. 15).
    tangent_params : sequence of str
        One entry per tangent direction: the plant parameter (one of :data:`TANGENT_SEEDS`) that
        seeds it, or ``""`` (the direction reaches the plant only through the magnet's tangent
        columns).  The state tangents are ``T`` (6, len(tangent_params)), zero at t0.
    """

    def __init__(self, model: PlantModel, x0, tangent_params=()):
        self.model = model
        self.x = np.array(x0, float)
        if self.x.shape != (6,) or not np.all(np.isfinite(self.x)):
            raise ValueError(f"initial state x0 = {x0!r} must be 6 finite numbers")
        self.n_rhs = 0
        self.tangent_params = tuple(tangent_params)
        if len(self.tangent_params) > K.MAX_NQ:
            raise ValueError(f"{len(self.tangent_params)} tangent directions, the kernels take at "
                             f"most {K.MAX_NQ}")
        for k, p in enumerate(self.tangent_params):
            if p != "" and p not in TANGENT_SEEDS:
                raise ValueError(f"tangent direction {k}: {p!r} is not a plant parameter the "
                                 f"tangents differentiate with respect to ({', '.join(TANGENT_SEEDS)}) "
                                 "nor empty")
        #: per direction, the z column of its seed (None: no seed)
        self._tan_seed = tuple(ITH + PLANT_PARAMS.index(p) if p else None
                               for p in self.tangent_params)
        #: per direction, whether it is seeded (always integrated)
        self._seeded = np.array([s is not None for s in self._tan_seed], dtype=bool)
        self.T = np.zeros((6, len(self.tangent_params)))
        #: the magnet-derivative columns of a magnet without any: zero, made once (read only)
        self._no_columns = tuple(np.zeros((3, len(self.tangent_params))) for _ in range(4))
        self._empty_columns = tuple(np.zeros((3, 0)) for _ in range(4))
        for a in self._no_columns + self._empty_columns:
            a.flags.writeable = False
        self._tan_sens: dict[tuple[int, ...], K.SensIndex] = {}

    def _tangent_sens(self, dirs: tuple[int, ...]) -> K.SensIndex:
        """The kernel's column index of the tangent directions ``dirs``: direction dirs[j] is
        column j, its magnet-derivative column j, and its seed's θ column if it has one."""
        sens = self._tan_sens.get(dirs)
        if sens is None:
            ints = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
            act = [(j, j) for j in range(len(dirs))]
            pl = [(j, self._tan_seed[d]) for j, d in enumerate(dirs) if self._tan_seed[d] is not None]
            sens = K.SensIndex((ints([q for _, q in act]), ints([i for i, _ in act]),
                                ints([c for _, c in pl]), ints([i for i, _ in pl])))
            self._tan_sens[dirs] = sens
        return sens

    def _magnet_columns(self, mag: MagnetState) -> tuple:
        """The magnet's tangent columns (d_pos, d_vel, d_moment, d_spin), one per direction
        (none given: zero; an integrator without directions ignores any)."""
        n = len(self.tangent_params)
        D = (mag.d_pos, mag.d_vel, mag.d_moment, mag.d_spin)
        if n == 0 or (mag.d_pos is NO_COLUMNS and mag.d_vel is NO_COLUMNS
                      and mag.d_moment is NO_COLUMNS and mag.d_spin is NO_COLUMNS):
            return self._no_columns
        if all(np.shape(a) == (3, 0) for a in D):
            return self._no_columns
        for name, a in zip(("d_pos", "d_vel", "d_moment", "d_spin"), D):
            if np.shape(a) != (3, n):
                raise ValueError(f"the magnet's {name} has shape {np.shape(a)}: the integrator has "
                                 f"{n} tangent directions, (3, {n}) expected")
        return D

    def active_directions(self, mag: MagnetState) -> tuple[int, ...]:
        """The directions whose columns must be integrated: seeded, with a non-zero magnet
        tangent or a non-zero state tangent (the others stay exactly zero)."""
        return self._active(self._magnet_columns(mag))

    def _active(self, D: tuple) -> tuple[int, ...]:
        """:meth:`active_directions` of the magnet-derivative columns ``D`` (one test per array
        over all directions at once, not per direction: this runs at every step)."""
        if not self.tangent_params:
            return ()
        if D is self._no_columns and not self._seeded.any() and not self.T.any():
            return ()  # the open-loop case: nothing seeded, no columns, T zero (a NaN is truthy)
        active = self._seeded | np.any(self.T != 0.0, axis=0)
        for a in D:
            active |= np.any(a != 0.0, axis=0)
        return tuple(np.flatnonzero(active).tolist())

    def advance(self, h: float, mag: MagnetState, n: int | None = None) -> None:
        """Advance by ``h`` seconds with the magnet at ``mag`` at the step start (its tangent
        columns: the directions' magnet derivatives, see :func:`tangent_magnet`).  ``n`` RK4
        substeps (default ``ceil(h / max_step)``) run in the compiled kernel
        :func:`helixplant.kernels.advance`; on failure the state stays as it was."""
        if n is None:
            n = max(1, math.ceil(h / self.model.params.max_step - 1e-9))
        dirs, x, T, D, sens = self._columns(mag)
        c = np.ascontiguousarray
        status, done = K.advance(x, T, n, h / n, c(mag.pos, float), c(mag.vel, float),
                                 c(mag.moment, float), c(mag.spin, float),
                                 *(c(a, float) for a in D), sens, self.model.arrays)
        self.n_rhs += 4 * (done + (status != K.OK))
        if status != K.OK:
            self.model.raise_status(status, x, mag.pos)
        self._store(dirs, x, T)

    def step(self, h: float, mag: MagnetState, max_substeps: int = 20000,
             opts: K.StepOpts | None = None) -> K.StepInfo:
        """One error-controlled communication step of ``h`` seconds (``hp_step``): RK4
        substeps, ceil(h / max_step) at first, refined from the embedded error estimate until
        every substep passes the tolerances (rtol, atol, atol_angle of the parameters), at most
        ``max_substeps``; the tangents on the same substeps.  Stops at a contact with the
        magnet's body (``info.contact``, ``info.advanced`` < h).  Returns the kernel's
        :class:`~helixplant.kernels.StepInfo`; raises :class:`ToleranceError` when the
        tolerance cannot be met (the state stays), or the kernel's other errors."""
        if opts is None:
            opts = self.model.step_opts(max_substeps)
        dirs, x, T, D, sens = self._columns(mag)
        c = np.ascontiguousarray
        status, info = K.step(x, T, h, c(mag.pos, float), c(mag.vel, float), c(mag.moment, float),
                              c(mag.spin, float), *(c(a, float) for a in D), sens,
                              self.model.arrays, opts)
        self.n_rhs += info.n_rhs
        if status == K.ERR_TOLERANCE:
            p = self.model.params
            raise ToleranceError(
                f"the RK4 substeps cannot meet the tolerance (rtol = {p.rtol!r}, atol = {p.atol!r} m, "
                f"atol_angle = {p.atol_angle!r} rad) within max_substeps = {opts.max_substeps}: "
                f"{info.advanced!r} s into the step the scaled error estimate is {info.err:.4g} "
                f"with {info.substeps} substeps, the robot's head {info.distance:.4g} m from the "
                f"magnet's centre", info)
        if status != K.OK:
            self.model.raise_status(status, x, mag.pos)
        self._store(dirs, x, T)
        return info

    def _columns(self, mag: MagnetState):
        """The kernel's columns for this step: (directions, x, T, the magnet-derivative columns
        D, the SensIndex), x and T copies of the directions integrated."""
        D = self._magnet_columns(mag)
        dirs = self._active(D)
        if not dirs:  # no column to integrate: the kernel gets empty ones
            return dirs, self.x.copy(), np.zeros((6, 0)), self._empty_columns, self._tangent_sens(dirs)
        c = np.ascontiguousarray
        cols = list(dirs)
        D = tuple(c(a[:, cols]) for a in D)
        return dirs, self.x.copy(), c(self.T[:, cols]), D, self._tangent_sens(dirs)

    def _store(self, dirs, x: np.ndarray, T: np.ndarray) -> None:
        if dirs:
            full = self.T.copy()
            full[:, list(dirs)] = T
            self.x, self.T = x, full
        else:
            self.x = x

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
             tangents=(), record_every: int = 1) -> dict:
    """Integrate from 0 to ``t_end`` in communication steps ``h`` with a uniformly moving magnet.

    ``tangents``: names from :data:`SENS_PARAMS`, one tangent direction each: an actuator
    parameter (f, p, moment) through the magnet's own tangent column of that name (the prescribed
    motions :func:`radial_magnet`, :func:`axial_magnet` carry them), a plant parameter as the
    direction's seed.

    Returns
    -------
    dict with ``t`` (n,), ``x`` (n, 6), ``T`` (n, 6, len(tangents)), ``omega`` (n, 3),
    ``field_rate`` (n, 3), ``spin_rate`` (n,), ``n_rhs``, ``tangents``.
    """
    n_steps = int(round(t_end / h))
    if n_steps <= 0 or abs(n_steps * h - t_end) > 1e-9 * max(1.0, t_end):
        raise ValueError(f"t_end = {t_end!r} must be a positive whole multiple of h = {h!r}")
    unknown = [p for p in tangents if p not in SENS_PARAMS]
    if unknown:
        raise ValueError(f"unknown tangent parameter {unknown[0]!r}; known: {SENS_PARAMS}")
    integ = PlantIntegrator(model, x0, [p if p in PLANT_PARAMS else "" for p in tangents])
    magnet = seeded_magnet(magnet, tangents)
    ts, xs, Ts, om, fr, sr = [], [], [], [], [], []

    def rec(k):
        mag = magnet.advanced(k * h)
        out = integ.outputs(mag)
        ts.append(k * h)
        xs.append(integ.x.copy())
        Ts.append(integ.T.copy())
        om.append(out["omega"])
        fr.append(out["field_rate"])
        sr.append(out["spin_rate"])

    rec(0)
    for k in range(n_steps):
        integ.advance(h, magnet.advanced(k * h))
        if (k + 1) % record_every == 0 or k + 1 == n_steps:
            rec(k + 1)
    return {"t": np.array(ts), "x": np.array(xs), "T": np.array(Ts), "omega": np.array(om),
            "field_rate": np.array(fr), "spin_rate": np.array(sr), "n_rhs": integ.n_rhs,
            "tangents": tuple(tangents)}


def seeded_magnet(magnet: MagnetState, tangents) -> MagnetState:
    """``magnet`` with one tangent column per name of ``tangents`` (:data:`SENS_PARAMS`): an
    actuator parameter's is the magnet's column of that parameter (its columns follow
    :data:`ACTUATOR_PARAMS`), a plant parameter's is zero."""
    def cols(a):
        return np.column_stack([a[:, ACTUATOR_PARAMS.index(p)] if p in ACTUATOR_PARAMS else np.zeros(3)
                                for p in tangents]) if len(tangents) else np.zeros((3, 0))
    return MagnetState(magnet.pos, magnet.vel, magnet.moment, magnet.spin, cols(magnet.d_pos),
                       cols(magnet.d_vel), cols(magnet.d_moment), cols(magnet.d_spin))
