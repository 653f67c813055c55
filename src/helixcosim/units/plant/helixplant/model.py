"""The 6-DOF magneto-hydrodynamic model g(x, u, λ) and its exact Jacobians.

State x = (x, y, z, α, β, γ): position of the centre of mass in the lab frame
[m] and the orientation, R_Lab = Rz(γ) Ry(β) Rx(α) (Eq. 9) [rad].

Inputs u: the actuator magnet's position p_m [m] (absolute, or the offset from
the robot's CoM in ``position_mode`` 1 = ideal radial control), its dipole
moment M [A m^2] and spin angular velocity Ω [rad/s].

Balance (Eq. 4): M_body(x, λ) (U_b, ω_b) = R_Labᵀ (F_m + F_g, τ_m + τ_g), with the
resistance matrix of Eqs. 6–8 (tail segments weighted by the medium they are
in, head switching with its centre), then ẋ = (R_Lab U_b, E(α, β)⁻¹ ω_b).

:meth:`PlantModel.rhs` returns g and, on request, the exact Jacobian
J = ∂g/∂z with z = (x [6], p_m [3], M [3], Ω [3], θ [5]), θ the plant
parameters of :data:`PLANT_PARAMS`, by forward propagation of hand-derived
partial derivatives (no finite differences).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from . import kernels as K
from .drag import head_matrices, local_coefficients, segment_matrices
from .geometry import HelixGeometry, discretise

__all__ = [
    "PLANT_PARAMS", "ACTUATOR_PARAMS", "SENS_PARAMS", "STATE_NAMES", "PlantParams",
    "PlantModel", "EulerSingularityError", "rotation_zyx", "NZ",
]

STATE_NAMES = ("x", "y", "z", "alpha", "beta", "gamma")
#: plant parameters whose sensitivities the plant can compute directly
PLANT_PARAMS = ("eta1", "eta2", "eta_gel", "E_gel", "m_head")
#: actuator parameters, through the chain rule on the magnet-state inputs
ACTUATOR_PARAMS = ("f", "p", "moment")
SENS_PARAMS = ACTUATOR_PARAMS + PLANT_PARAMS
#: layout of z: x (0-5), p_m (6-8), M (9-11), Omega (12-14), theta (15-19); defined by the kernels
ITH, NZ = K.ITH, K.NZ
if NZ != 15 + len(PLANT_PARAMS):  # pragma: no cover - the kernels and this table must agree
    raise ImportError(f"kernels.NZ = {NZ} does not match 15 + {len(PLANT_PARAMS)} plant parameters")
OMEGA_FLOOR = 2 * np.pi * 0.1  # rad/s, lower bound of the robot's spin rate in the gel's Kelvin-Voigt term
#: the gel's elastic modulus calibrated on the 2 Hz oil -> gel slow-down of the paper's Fig. 7
#: (2.5 -> 0.5 mm/s: ratio 0.20 at f = 2 Hz, p = 82 mm; helixplant.gel.calibrate_gel_modulus
#: gives 950.3 Pa); the paper measured 688 Pa
E_GEL_CALIBRATED = 950.0
#: default tolerances of the plant's error-controlled RK4 (``hp_step``): loose enough that the
#: first attempt, ceil(h / max_step) substeps, passes wherever that fixed policy was accurate
#: (fig2, fig5, fig8, line unchanged), tight enough to catch a step the fixed policy got wrong
RTOL = 1e-5
ATOL = 1e-7        # m
ATOL_ANGLE = 1e-4  # rad


class EulerSingularityError(ArithmeticError):
    """The orientation reached the Euler-angle singularity β = ±π/2."""


@dataclass(frozen=True)
class PlantParams:
    """All plant parameters, SI units (defaults: the paper's robot in silicone oil: L = 11.7 mm,
    pitch 3 mm, helix diameter 1.2 mm, filament diameter 0.12 mm, a 1 mm x 1 mm NdFeB disk head).

    Attributes
    ----------
    geometry : HelixGeometry
    n_segments : int
        Number of arc-length segments of the tail.
    drag_model : {"lighthill", "gray_hancock"}
    eta1, eta2 : float
        Viscosities of medium 1 and (Newtonian) medium 2 [Pa s].
    rho1, rho2 : float
        Densities of media 1 and 2 [kg/m^3] (silicone oil 971).
    medium2_model : {"newtonian", "gel"}
    eta_gel : float
        Gel viscosity [Pa s] (measured 0.77-4.39 Pa s over 2-25 Hz; 4.39 at 2 Hz).
    E_gel : float
        Gel elastic modulus [Pa] (Kelvin-Voigt, shear modulus E/3).  The gel resists every
        motion of each segment viscously (η_gel), and the motion that is not the spin about
        the robot's own axis (translation, tilt: the body displacing fresh gel) also with
        |η*| = sqrt(η_gel² + (E/(3ω))²), ω the robot's own spin rate (see the C kernels).
        Default: :data:`E_GEL_CALIBRATED`, calibrated on the 2 Hz slow-down (the paper
        measured 688 Pa); E = 0 makes the gel a Newtonian fluid of viscosity η_gel.
    interface_point, interface_normal : tuple
        The plane separating the media; medium 2 is where n·(q − q0) > 0 [m], [-].
    interface_width : float
        Width w [m] of the smooth step σ = (1 + tanh(d/w))/2 that assigns a
        segment to medium 2 (0 = sharp; the smooth step keeps the sensitivities
        defined through the crossing).
    m_head : float
        Magnitude of the head's dipole moment [A m^2] (6.23e-4).
    magnetic_force, gravity : bool
        Include the magnetic force (Eq. 1) / gravity and buoyancy (Eq. 5).
    g : float
        Gravitational acceleration [m/s^2], along −z.
    buoyancy_torque_printed : bool
        Use Eq. 5 as printed, τ_g = (r_CoV − r_CoM) x V(ρ_r − ρ_f) g, instead of
        the physical (r_CoV − r_CoM) x (−ρ_f V g) (the buoyancy acts at the centre of
        volume; as printed, Eq. 5 takes the net weight, opposite in sign).
    position_mode : int
        0: magnet position input is absolute (lab frame); 1: it is the offset of
        the magnet from the robot's CoM (ideal radial control).
    max_step : float
        Largest internal RK4 substep [s] (the first attempt of every step takes
        ceil(h / max_step) equal substeps).
    rtol, atol, atol_angle : float
        Tolerances of the local error estimate of every RK4 substep (``hp_step``): component i
        passes when |e_i| <= atol_i + rtol max(|x_i|, |x_i new|), atol_i = ``atol`` [m] for
        x, y, z and ``atol_angle`` [rad] for the Euler angles (two, because the state mixes
        metres and radians); [1], [m], [rad].
    magnet_radius, magnet_height : float
        The actuator magnet's body, a disk centred at the magnet position with its axis along
        the magnet's spin axis [m] (the paper's N45 magnet, 35 mm x 20 mm; both 0: a point).
    max_reynolds : float
        Largest admissible Reynolds number |U| L rho / eta of the robot [1] (Stokes flow).
    """

    geometry: HelixGeometry = field(default_factory=HelixGeometry)
    n_segments: int = 96
    drag_model: str = "lighthill"
    eta1: float = 5.0
    eta2: float = 10.0
    rho1: float = 971.0
    rho2: float = 971.0
    medium2_model: str = "newtonian"
    eta_gel: float = 4.39
    E_gel: float = E_GEL_CALIBRATED
    interface_point: tuple[float, float, float] = (0.048, 0.0, 0.0)
    interface_normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    interface_width: float = 1e-4
    m_head: float = 6.23e-4
    magnetic_force: bool = True
    gravity: bool = True
    g: float = 9.81
    buoyancy_torque_printed: bool = False
    position_mode: int = 1
    max_step: float = 5e-3
    rtol: float = RTOL
    atol: float = ATOL
    atol_angle: float = ATOL_ANGLE
    magnet_radius: float = 0.0175
    magnet_height: float = 0.02
    max_reynolds: float = 0.1

    def problems(self) -> list[str]:
        """The invalid parameters, each named with its value (empty when valid)."""
        out = list(self.geometry.problems())
        pos = ["eta1", "eta2", "eta_gel", "m_head", "max_step", "rho1", "rho2"]
        for name in pos:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                out.append(f"{name} = {v!r} must be a positive finite number")
        for name in ("E_gel", "g", "interface_width", "rtol", "atol", "atol_angle",
                     "magnet_radius", "magnet_height"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                out.append(f"{name} = {v!r} must be a non-negative finite number")
        if not (self.rtol + self.atol > 0 and self.rtol + self.atol_angle > 0):
            out.append(f"rtol = {self.rtol!r}, atol = {self.atol!r} m, atol_angle = "
                       f"{self.atol_angle!r} rad: a tolerance of zero for every component")
        if not (isinstance(self.max_reynolds, (int, float)) and self.max_reynolds > 0):
            out.append(f"max_reynolds = {self.max_reynolds!r} must be positive")
        r, hr = self.magnet_radius, self.magnet_height
        if math.isfinite(r) and math.isfinite(hr) and (r > 0) != (hr > 0):
            out.append(f"magnet_radius = {r!r} m and magnet_height = {hr!r} m: both positive "
                       "(a disk) or both 0 (a point magnet)")
        if self.drag_model not in ("lighthill", "gray_hancock"):
            out.append(f"drag_model = {self.drag_model!r} must be 'lighthill' or 'gray_hancock'")
        if self.medium2_model not in ("newtonian", "gel"):
            out.append(f"medium2_model = {self.medium2_model!r} must be 'newtonian' or 'gel'")
        if not (isinstance(self.n_segments, (int, np.integer)) and 4 <= self.n_segments <= 100000):
            out.append(f"n_segments = {self.n_segments!r} must be an integer in [4, 100000]")
        if self.position_mode not in (0, 1):
            out.append(f"position_mode = {self.position_mode!r} must be 0 (absolute) or 1 (offset)")
        n = np.asarray(self.interface_normal, float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            out.append(f"interface_normal = {self.interface_normal!r} must be a non-zero 3-vector")
        q = np.asarray(self.interface_point, float)
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            out.append(f"interface_point = {self.interface_point!r} must be a finite 3-vector")
        return out

    def theta(self) -> np.ndarray:
        """The values of :data:`PLANT_PARAMS`, in order."""
        return np.array([getattr(self, n) for n in PLANT_PARAMS], float)

    def with_theta(self, **values: float) -> "PlantParams":
        return replace(self, **values)


def rotation_zyx(a: float, b: float, c: float, derivatives: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """R = Rz(c) Ry(b) Rx(a) and its partials dR/d(a, b, c), shape (3, 3), (3, 3, 3).

    dR/da = R [e_x]x, dR/db = R [Rx(a)ᵀ e_y]x, dR/dc = [e_z]x R.
    """
    R, dR = K.rotation(float(a), float(b), float(c), derivatives)
    return R, (dR if derivatives else None)


#: a x b for 3-vectors (the kernels' implementation)
cross = K.cross


class PlantModel:
    """The right-hand side g(x, u, λ) of Eq. 10 for one parameter set.

    Parameters
    ----------
    params : PlantParams
    """

    def __init__(self, params: PlantParams):
        problems = params.problems()
        if problems:
            raise ValueError("; ".join(problems))
        self.params = params
        self._step_opts: dict[int, K.StepOpts] = {}
        geom = params.geometry
        self.disc = disc = discretise(geom, int(params.n_segments))
        ct, cn = local_coefficients(geom, params.drag_model, 1.0)
        self.ct, self.cn = ct, cn
        self.G = segment_matrices(disc, ct, cn)               # (N, 6, 6), per unit viscosity
        self.G_flat = self.G.reshape(len(self.G), 36)
        self.W_tail = self.G.sum(axis=0)                      # the whole tail, per unit viscosity
        self.W_head = head_matrices(disc, geom.head_radius)
        self.points = disc.points
        self.head = disc.head
        self.cov = disc.cov
        self.e_m = disc.moment_direction
        # the helix axis (y = z = 0 in the geometric frame) passes through this point
        self.axis_point = np.array([0.0, -disc.com_geometric[1], -disc.com_geometric[2]])
        n = np.asarray(params.interface_normal, float)
        self.n_if = n / np.linalg.norm(n)
        self.c_if = float(self.n_if @ np.asarray(params.interface_point, float))
        self.width = float(params.interface_width)
        self.gvec = np.array([0.0, 0.0, -params.g]) if params.gravity else np.zeros(3)
        self.volume, self.mass = disc.volume, disc.mass
        self.theta = params.theta()
        #: the robot's length for its Reynolds number [m]: the helix's axial length plus the
        #: head's diameter (the head leads or trails the helix on its axis)
        self.robot_length = float(geom.length + 2.0 * geom.head_radius)
        reach = max(float(np.sqrt((self.points**2).sum(axis=1)).max()), float(np.linalg.norm(self.head)))
        # tanh(d/w) is exactly +-1 in float64 for |d| > 19.1 w: beyond reach + 25 w every
        # weight is saturated and the media sums are skipped
        saturation = reach + 25.0 * self.width if self.width > 0 else reach
        pr = np.zeros(K.N_PR)
        pr[[K.PR_WIDTH, K.PR_C, K.PR_MASS, K.PR_VOL, K.PR_RHO1, K.PR_RHO2, K.PR_SAT, K.PR_MIND2,
            K.PR_OMFLOOR]] = [self.width, self.c_if, self.mass, self.volume, params.rho1,
                              params.rho2, saturation, (2 * geom.head_radius) ** 2, OMEGA_FLOOR]
        flags = np.zeros(K.N_FLAGS, dtype=np.int64)
        flags[K.FL_POSMODE] = params.position_mode
        flags[K.FL_FORCE] = int(params.magnetic_force)
        flags[K.FL_PRINTED] = int(params.buoyancy_torque_printed)
        gel = params.medium2_model == "gel"
        flags[K.FL_GEL] = int(gel)
        # the inverse resistance wholly in one medium is a constant, except in the gel, whose
        # |eta*| follows the robot's spin rate
        sides = (0,) if gel else (0, 1)
        flags[K.FL_SATCACHE] = sum(1 << side for side in sides)
        self.arrays = K.ModelArrays((self.theta, flags, pr, self.points, self.G_flat, self.W_tail,
                                     self.W_head, self.head, self.cov, self.e_m, self.axis_point,
                                     self.n_if, self.gvec, np.zeros((2, 6, 6))))
        for side in sides:
            x = np.zeros(6)
            x[:3] = self.n_if * (self.c_if + (1 if side else -1) * 2 * saturation)
            self.arrays[-1][side] = np.linalg.inv(K.resistance_body(x, 0.0, self.arrays))

    def resistance_matrix(self, x: np.ndarray, spin: float = 0.0,
                          frame: str = "lab") -> np.ndarray:
        """The 6x6 resistance matrix about the CoM at state ``x`` (Eqs. 6-8).

        Parameters
        ----------
        x : ndarray, shape (6,)
        spin : float
            The robot's spin rate about its own axis, ω_b · e1 [rad/s] (only the gel uses it;
            its Kelvin-Voigt term is floored at 2π 0.1 rad/s).
        frame : {"lab", "body"}
            "lab" returns blockdiag(R, R) M_body blockdiag(R, R)ᵀ.

        Returns
        -------
        ndarray, shape (6, 6) [N s/m, N s, N m s]
        """
        x = np.ascontiguousarray(x, dtype=float)
        M = K.resistance_body(x, float(spin), self.arrays)
        R, _ = rotation_zyx(x[3], x[4], x[5], False)
        if frame == "body":
            return M
        if frame != "lab":
            raise ValueError(f"frame = {frame!r} must be 'lab' or 'body'")
        T = np.zeros((6, 6))
        T[:3, :3] = T[3:, 3:] = R
        return T @ M @ T.T

    # ------------------------------------------------------------- rhs
    def rhs(self, x: np.ndarray, pm: np.ndarray, M: np.ndarray, Om: np.ndarray,
            jac: bool = False, aux: bool = False):
        """Evaluate ẋ = g(x, u, λ) (compiled kernel :func:`helixplant.kernels.rhs`).

        Parameters
        ----------
        x : ndarray, shape (6,)
            State (m, m, m, rad, rad, rad).
        pm, M, Om : ndarray, shape (3,)
            Magnet position [m] (absolute or offset, see ``position_mode``),
            dipole moment [A m^2], spin angular velocity [rad/s].
        jac : bool
            Also return J = ∂g/∂z, shape (6, NZ), z = (x, p_m, M, Ω, θ).
        aux : bool
            Also return a dict of diagnostic outputs.

        Returns
        -------
        g : ndarray, shape (6,)
        J : ndarray, shape (6, NZ) or None
        info : dict or None
        """
        x = np.ascontiguousarray(x, dtype=float)
        pm = np.ascontiguousarray(pm, dtype=float)
        M = np.ascontiguousarray(M, dtype=float)
        Om = np.ascontiguousarray(Om, dtype=float)
        g = np.empty(6)
        J = np.zeros((6, NZ)) if jac else None  # (written only when asked for)
        a = np.zeros(K.N_AUX) if aux else None
        status = K.rhs(x, pm, M, Om, self.arrays, jac, aux, g, J, a)
        if status != K.OK:
            self.raise_status(status, x, pm)
        info = None
        if aux:
            info = {"U": a[K.AUX_U:K.AUX_U + 3], "omega": a[K.AUX_W:K.AUX_W + 3],
                    "B": a[K.AUX_B:K.AUX_B + 3], "F_m": a[K.AUX_FM:K.AUX_FM + 3],
                    "tau_m": a[K.AUX_TM:K.AUX_TM + 3], "axis": a[K.AUX_AXIS:K.AUX_AXIS + 3],
                    "tail_fraction": float(a[K.AUX_TAIL]), "head_sigma": float(a[K.AUX_HEADSIG]),
                    "dB_dd": a[K.AUX_DBDD:K.AUX_DBDD + 9].reshape(3, 3),
                    "dB_dM": a[K.AUX_DBDM:K.AUX_DBDM + 9].reshape(3, 3),
                    "head_velocity": a[K.AUX_HEADV:K.AUX_HEADV + 3],
                    "eta_r": float(a[K.AUX_ETAR]),
                    "R": rotation_zyx(x[3], x[4], x[5], False)[0]}
        return g, J, info

    def step_opts(self, max_substeps: int) -> K.StepOpts:
        """The options of the error-controlled step (``hp_step``) for these parameters, made
        once per ``max_substeps`` (the kernel only reads them; do not change the one returned)."""
        opts = self._step_opts.get(max_substeps)
        if opts is None:
            opts = self._step_opts[max_substeps] = self._new_step_opts(max_substeps)
        return opts

    def _new_step_opts(self, max_substeps: int) -> K.StepOpts:
        p, geom = self.params, self.params.geometry
        return K.StepOpts(float(p.rtol), float(p.atol), float(p.atol_angle), float(p.max_step),
                          int(max_substeps), float(p.magnet_radius), float(p.magnet_height),
                          float(geom.head_radius), float(geom.filament_radius))

    def reynolds(self, U, head_sigma: float) -> float:
        """The robot's Reynolds number |U| L rho / eta [1] (``hp_reynolds``) at CoM velocity
        ``U`` [m/s], the head's medium-2 weight ``head_sigma``, L = :attr:`robot_length`."""
        return K.reynolds(U, head_sigma, self.robot_length, self.arrays)

    def magnet_and_head(self, x: np.ndarray, pm: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Where the actuator magnet and the robot's head are at state ``x`` with the magnet input
        ``pm`` (absolute, or the offset from the CoM in position_mode 1): the magnet's absolute
        position, the head's position (lab frame) [m] and their distance [m] (for the messages
        that name them)."""
        x = np.asarray(x, dtype=float)
        pm = np.asarray(pm, dtype=float)
        R, _ = rotation_zyx(x[3], x[4], x[5], False)
        head = x[:3] + R @ self.head
        pabs = pm + x[:3] if self.params.position_mode == 1 else pm
        return pabs, head, float(np.linalg.norm(head - pabs))

    def raise_status(self, status: int, x: np.ndarray, pm: np.ndarray) -> None:
        """Turn a kernel status into the error it stands for, naming the values."""
        if status == K.ERR_EULER:
            raise EulerSingularityError(
                f"beta = {x[4]!r} rad reached the Euler-angle singularity (|cos beta| < 1e-6); "
                "the orientation cannot be represented by (alpha, beta, gamma) there")
        if status == K.ERR_MAGNET:
            pabs, head, dist = self.magnet_and_head(x, pm)
            raise ValueError(f"actuator magnet at {pabs.tolist()} m is at the robot's head "
                             f"({head.tolist()} m): distance {dist!r} m")
        if status == K.ERR_GEL:
            raise ArithmeticError(
                f"the gel's balance at x = {x.tolist()} has no spin rate consistent with its "
                f"Kelvin-Voigt resistance (E_gel = {self.params.E_gel!r} Pa, eta_gel = "
                f"{self.params.eta_gel!r} Pa s): Newton on the spin rate did not converge")
        if status == K.ERR_SINGULAR:
            raise ArithmeticError(f"the resistance matrix at x = {x.tolist()} is singular")
        raise FloatingPointError(f"the state became non-finite: x = {x.tolist()}")
