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
J = ∂g/∂z with z = (x [6], p_m [3], M [3], Ω [3], θ [6]), θ the plant
parameters of :data:`PLANT_PARAMS`, by forward propagation of hand-derived
partial derivatives (no finite differences).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .drag import head_matrices, local_coefficients, segment_matrices, skew
from .geometry import HelixGeometry, discretise
from .magnet import field as dipole_field, field_and_jacobians, force as dipole_force, force_and_jacobians

__all__ = [
    "PLANT_PARAMS", "ACTUATOR_PARAMS", "SENS_PARAMS", "STATE_NAMES", "PlantParams",
    "PlantModel", "EulerSingularityError", "rotation_zyx", "NZ",
]

STATE_NAMES = ("x", "y", "z", "alpha", "beta", "gamma")
#: plant parameters whose sensitivities the plant can compute directly
PLANT_PARAMS = ("eta1", "eta2", "eta_gel", "E_gel", "k_gel", "m_head")
#: actuator parameters, through the chain rule on the magnet-state inputs
ACTUATOR_PARAMS = ("f", "p", "moment")
SENS_PARAMS = ACTUATOR_PARAMS + PLANT_PARAMS
#: layout of z: x (0-5), p_m (6-8), M (9-11), Omega (12-14), theta (15-20)
IX, IPM, IM, IOM, ITH = slice(0, 6), slice(6, 9), slice(9, 12), slice(12, 15), 15
NZ = 15 + len(PLANT_PARAMS)
OMEGA_FLOOR = 2 * np.pi * 0.1  # rad/s, lower bound of the field rate in the Kelvin-Voigt term


class EulerSingularityError(ArithmeticError):
    """The orientation reached the Euler-angle singularity β = ±π/2."""


@dataclass(frozen=True)
class PlantParams:
    """All plant parameters, SI units (defaults: the paper's robot in silicone oil, brief §1).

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
        Gel elastic modulus [Pa] (688 Pa); enters only with ``gel_kelvin_voigt``.
    k_gel : float
        Factor on the translational resistance in the gel [-]; calibrated to the
        measured fivefold slow-down oil -> gel at 2 Hz (brief §6).
    gel_kelvin_voigt : bool
        If true the gel's viscosity is |η*| = sqrt(η_gel² + (E/(3ω))²), ω the
        field's rotation rate (Kelvin-Voigt, G = E/3).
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
        the physical (r_CoV − r_CoM) x (−ρ_f V g) (brief §9).
    position_mode : int
        0: magnet position input is absolute (lab frame); 1: it is the offset of
        the magnet from the robot's CoM (ideal radial control).
    max_step : float
        Largest internal RK4 step [s].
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
    E_gel: float = 688.0
    k_gel: float = 5.0
    gel_kelvin_voigt: bool = False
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

    def problems(self) -> list[str]:
        """The invalid parameters, each named with its value (empty when valid)."""
        out = list(self.geometry.problems())
        pos = ["eta1", "eta2", "eta_gel", "k_gel", "m_head", "max_step", "rho1", "rho2"]
        for name in pos:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                out.append(f"{name} = {v!r} must be a positive finite number")
        for name in ("E_gel", "g", "interface_width"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                out.append(f"{name} = {v!r} must be a non-negative finite number")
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


_KX = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
_KZ = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def rotation_zyx(a: float, b: float, c: float, derivatives: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """R = Rz(c) Ry(b) Rx(a) and its partials dR/d(a, b, c), shape (3, 3), (3, 3, 3).

    dR/da = R [e_x]x, dR/db = R [Rx(a)ᵀ e_y]x, dR/dc = [e_z]x R.
    """
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    R = np.array([
        [cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa],
        [sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa],
        [-sb, cb * sa, cb * ca],
    ])
    if not derivatives:
        return R, None
    # [Rx(a)^T e_y]x with Rx(a)^T e_y = (0, ca, -sa)
    Ky = np.array([[0.0, sa, ca], [-sa, 0.0, 0.0], [-ca, 0.0, 0.0]])
    dR = np.stack([R @ _KX, R @ Ky, _KZ @ R])
    return R, dR


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for two 3-vectors (much faster than np.cross for single vectors)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _upper_left(W: np.ndarray) -> np.ndarray:
    """The translational (U-U) block of a (6, 6, ...) array, zero elsewhere."""
    P = np.zeros_like(W)
    P[:3, :3] = W[:3, :3]
    return P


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
        geom = params.geometry
        self.disc = disc = discretise(geom, int(params.n_segments))
        ct, cn = local_coefficients(geom, params.drag_model, 1.0)
        self.ct, self.cn = ct, cn
        self.G = segment_matrices(disc, ct, cn)               # (N, 6, 6), per unit viscosity
        self.G_flat = self.G.reshape(len(self.G), 36)
        Gsum = self.G.sum(axis=0)
        self.T_tail = _upper_left(Gsum)
        self.Q_tail = Gsum - self.T_tail
        H0 = head_matrices(disc, geom.head_radius)
        self.A_head = _upper_left(H0)
        self.B_head = H0 - self.A_head
        self.points = disc.points
        self.head = disc.head
        self.cov = disc.cov
        self.e_m = disc.moment_direction
        n = np.asarray(params.interface_normal, float)
        self.n_if = n / np.linalg.norm(n)
        self.c_if = float(self.n_if @ np.asarray(params.interface_point, float))
        self.width = float(params.interface_width)
        self.gvec = np.array([0.0, 0.0, -params.g]) if params.gravity else np.zeros(3)
        self.volume, self.mass = disc.volume, disc.mass
        self.theta = params.theta()
        self._min_d2 = (2 * geom.head_radius) ** 2
        n_pts = len(self.points)
        self._ones, self._zeros = np.ones(n_pts), np.zeros(n_pts)
        reach = max(float(np.sqrt((self.points**2).sum(axis=1)).max()), float(np.linalg.norm(self.head)))
        # tanh(d/w) is exactly +-1 in float64 for |d| > 19.1 w; margin to 25 w
        self._saturation_distance = reach + 25.0 * self.width if self.width > 0 else reach
        self._cache: dict = {}

    # ----------------------------------------------------------- media
    def _saturated(self, side: float) -> tuple[np.ndarray, np.ndarray]:
        return (self._ones if side else self._zeros), self._zeros

    def _resistance(self, sig: np.ndarray, sh: float, ab: tuple, saturated: bool):
        """(Xa1, Xa2, Xb1, Xb2, M⁻¹): the resistance matrix is a1 Xa1 + a2 Xa2 + b1 Xb1 + b2 Xb2.

        Cached when the robot is wholly in one medium (every weight saturated at 0 or 1)."""
        key = (sh, ab) if saturated else None
        if key is not None and key in self._cache:
            return self._cache[key]
        W = (sig @ self.G_flat).reshape(6, 6)
        PW = _upper_left(W)
        Xa1 = self.T_tail - PW + (1.0 - sh) * self.A_head
        Xa2 = PW + sh * self.A_head
        Xb1 = self.Q_tail - (W - PW) + (1.0 - sh) * self.B_head
        Xb2 = (W - PW) + sh * self.B_head
        a1, b1, a2, b2 = ab
        out = (Xa1, Xa2, Xb1, Xb2, np.linalg.inv(a1 * Xa1 + a2 * Xa2 + b1 * Xb1 + b2 * Xb2))
        if key is not None:
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = out
        return out

    def _step(self, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Smooth medium indicator σ(d) and dσ/dd."""
        if self.width <= 0.0:
            return (d > 0.0).astype(float), np.zeros_like(d)
        th = np.tanh(d / self.width)
        return 0.5 * (1.0 + th), 0.5 * (1.0 - th * th) / self.width

    def _medium_coefficients(self, Om: np.ndarray, jac: bool):
        """(a1, b1, a2, b2): translational and other coefficient scales of each medium [Pa s].

        Returns the values and, if ``jac``, their gradients w.r.t. z, shape (4, NZ).
        """
        p = self.params
        th = self.theta
        eta1, eta2, eta_gel, E, k = th[0], th[1], th[2], th[3], th[4]
        D = np.zeros((4, NZ)) if jac else None
        if p.medium2_model == "newtonian":
            a2 = b2 = eta2
            if jac:
                D[2, ITH + 1] = D[3, ITH + 1] = 1.0
        else:
            if p.gel_kelvin_voigt:
                wn = math.sqrt(float(Om @ Om))
                w = max(wn, OMEGA_FLOOR)
                el = E / (3.0 * w)
                he = math.sqrt(eta_gel**2 + el**2)
            else:
                he, el, wn, w = eta_gel, 0.0, 0.0, 1.0
            b2, a2 = he, k * he
            if jac:
                dhe = np.zeros(NZ)
                dhe[ITH + 2] = eta_gel / he
                if p.gel_kelvin_voigt:
                    dhe[ITH + 3] = el / (3.0 * w) / he
                    if wn > OMEGA_FLOOR:
                        dhe[IOM] = -el * el / he * Om / (wn * wn)
                D[3] = dhe
                D[2] = k * dhe
                D[2, ITH + 4] += he
        if jac:
            D[0, ITH] = D[1, ITH] = 1.0
        return (eta1, eta1, a2, b2), D

    def resistance_matrix(self, x: np.ndarray, Om: np.ndarray | None = None,
                          frame: str = "lab") -> np.ndarray:
        """The 6x6 resistance matrix about the CoM at state ``x`` (Eqs. 6-8).

        Parameters
        ----------
        x : ndarray, shape (6,)
        Om : ndarray, shape (3,), optional
            Field rotation vector [rad/s] (only the Kelvin-Voigt gel uses it).
        frame : {"lab", "body"}
            "lab" returns blockdiag(R, R) M_body blockdiag(R, R)ᵀ.

        Returns
        -------
        ndarray, shape (6, 6) [N s/m, N s, N m s]
        """
        R, _ = rotation_zyx(x[3], x[4], x[5])
        r = np.asarray(x[:3], float)
        sig, _ = self._step((self.points @ R.T + r) @ self.n_if - self.c_if)
        sh = float(self._step(float((r + R @ self.head) @ self.n_if) - self.c_if)[0])
        (a1, b1, a2, b2), _ = self._medium_coefficients(np.zeros(3) if Om is None else Om, False)
        W = (sig @ self.G_flat).reshape(6, 6)
        PW = _upper_left(W)
        M = (a1 * (self.T_tail - PW + (1 - sh) * self.A_head) + a2 * (PW + sh * self.A_head)
             + b1 * (self.Q_tail - (W - PW) + (1 - sh) * self.B_head) + b2 * ((W - PW) + sh * self.B_head))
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
        """Evaluate ẋ = g(x, u, λ).

        Parameters
        ----------
        x : ndarray, shape (6,)
            State (m, m, m, rad, rad, rad).
        pm, M, Om : ndarray, shape (3,)
            Magnet position [m] (absolute or offset, see ``position_mode``),
            dipole moment [A m^2], spin angular velocity [rad/s].
        jac : bool
            Also return J = ∂g/∂z, shape (6, NZ).
        aux : bool
            Also return a dict of diagnostic outputs.

        Returns
        -------
        g : ndarray, shape (6,)
        J : ndarray, shape (6, NZ) or None
        info : dict or None
        """
        p = self.params
        alpha, beta, gamma = x[3], x[4], x[5]
        cb = math.cos(beta)
        if abs(cb) < 1e-6:
            raise EulerSingularityError(
                f"beta = {beta!r} rad reached the Euler-angle singularity (|cos beta| < 1e-6); "
                "the orientation cannot be represented by (alpha, beta, gamma) there")
        R, dR = rotation_zyx(alpha, beta, gamma, jac)
        r = x[:3]
        m_mag = self.theta[5]
        hl = R @ self.head
        em_l = R @ self.e_m
        m = m_mag * em_l
        pabs = pm + r if p.position_mode == 1 else pm
        d = r + hl - pabs
        dd = float(d @ d)
        if not math.isfinite(dd) or dd < self._min_d2:
            raise ValueError(f"actuator magnet at {pabs.tolist()} m is at the robot's head "
                             f"({(r + hl).tolist()} m): distance {float(np.sqrt(d @ d))!r} m")

        if jac or aux:
            B, dB_dd, dB_dM = field_and_jacobians(d, M)
        else:
            B, dB_dd, dB_dM = dipole_field(d, M), None, None
        if p.magnetic_force and jac:
            F_m, dF_dd, dF_dM, dF_dm = force_and_jacobians(d, M, m)
        elif p.magnetic_force:
            F_m = dipole_force(d, M, m)
        else:
            F_m = np.zeros(3)
        tau = cross(m, B) + cross(hl, F_m)

        # media: segment positions in the lab frame (skipped when the whole robot is far
        # enough from the plane for every smooth step to be saturated)
        dc = float(r @ self.n_if) - self.c_if
        if abs(dc) > self._saturation_distance:
            qs = None
            side = 1.0 if dc > 0 else 0.0
            sig, dsig = self._saturated(side)
            sh, dsh = side, 0.0
        else:
            qs = self.points @ R.T + r
            sig, dsig = self._step(qs @ self.n_if - self.c_if)
            sh, dsh = self._step(float((r + hl) @ self.n_if) - self.c_if)
            sh = float(sh)
        (a1, b1, a2, b2), Dab = self._medium_coefficients(Om, jac)

        # gravity and buoyancy: weight at the CoM, buoyancy at the CoV
        rho_f = p.rho1 + (p.rho2 - p.rho1) * sh
        cvl = R @ self.cov
        V = self.volume
        F_g = (self.mass - rho_f * V) * self.gvec
        fb = ((self.mass - rho_f * V) if p.buoyancy_torque_printed else -rho_f * V) * self.gvec
        tau = tau + cross(cvl, fb)
        F = F_m + F_g

        # resistance matrix, body frame
        Xa1, Xa2, Xb1, Xb2, Minv = self._resistance(sig, sh, (a1, b1, a2, b2), qs is None)
        Mres = None
        f6 = np.concatenate([R.T @ F, R.T @ tau])
        v = Minv @ f6
        Ub, wb = v[:3], v[3:]
        U = R @ Ub

        sa, ca = math.sin(alpha), math.cos(alpha)
        tb = math.tan(beta)
        tt = wb[1] * sa + wb[2] * ca
        g = np.array([U[0], U[1], U[2], wb[0] + tt * tb, wb[1] * ca - wb[2] * sa, tt / cb])

        J = None
        if jac:
            J = self._jacobian(R, dR, r, hl, em_l, m, m_mag, d, B, dB_dd, dB_dM, F_m,
                               (dF_dd, dF_dM, dF_dm) if p.magnetic_force else None,
                               qs, dsig, sh, dsh, rho_f, cvl, fb, F, tau, Dab, Mres, Minv, v,
                               Xa1, Xa2, Xb1, Xb2, (a1, b1, a2, b2), sa, ca, tb, cb, tt, wb, Ub)
        info = None
        if aux:
            info = {"U": U, "omega": R @ wb, "B": B, "axis": R[:, 0], "tail_fraction": float(sig.mean()),
                    "head_sigma": sh, "F_m": F_m, "tau_m": cross(m, B), "R": R,
                    "dB_dd": dB_dd, "dB_dM": dB_dM, "head_velocity": U + cross(R @ wb, hl)}
        return g, J, info

    def _jacobian(self, R, dR, r, hl, em_l, m, m_mag, d, B, dB_dd, dB_dM, F_m, dF, qs, dsig, sh,
                  dsh, rho_f, cvl, fb, F, tau, Dab, Mres, Minv, v, Xa1, Xa2, Xb1, Xb2, ab,
                  sa, ca, tb, cb, tt, wb, Ub):
        p = self.params
        I3 = np.eye(3)
        # d(head lab offset)/dz, d(moment)/dz, d(d)/dz, dM/dz
        Jhl = np.zeros((3, NZ))
        Jhl[:, 3:6] = (dR @ self.head).T
        Jm = np.zeros((3, NZ))
        Jm[:, 3:6] = m_mag * (dR @ self.e_m).T
        Jm[:, ITH + 5] = em_l
        Jd = Jhl.copy()
        if p.position_mode == 0:
            Jd[:, 0:3] += I3
        Jd[:, IPM] -= I3
        JB = dB_dd @ Jd
        JB[:, IM] += dB_dM
        if dF is not None:
            dF_dd, dF_dM, dF_dm = dF
            JFm = dF_dd @ Jd + dF_dm @ Jm
            JFm[:, IM] += dF_dM
        else:
            JFm = np.zeros((3, NZ))
        Jtau = -skew(B) @ Jm + skew(m) @ JB - skew(F_m) @ Jhl + skew(hl) @ JFm
        # head medium indicator and the fluid density
        Jsh = np.zeros(NZ)
        Jsh[0:3] = dsh * self.n_if
        Jsh[3:6] = dsh * (self.n_if @ (dR @ self.head).T)
        Jrho = (p.rho2 - p.rho1) * Jsh
        JFg = -self.volume * np.outer(self.gvec, Jrho)
        Jcvl = np.zeros((3, NZ))
        Jcvl[:, 3:6] = (dR @ self.cov).T
        Jtau = Jtau - skew(fb) @ Jcvl + skew(cvl) @ JFg
        JF = JFm + JFg
        # to the body frame
        Jf6 = np.zeros((6, NZ))
        Jf6[:3] = R.T @ JF
        Jf6[3:] = R.T @ Jtau
        dRT = np.transpose(dR, (0, 2, 1))
        Jf6[:3, 3:6] += (dRT @ F).T
        Jf6[3:, 3:6] += (dRT @ tau).T
        # resistance matrix derivative, applied to v: (dM/dz) v, shape (6, NZ), without forming dM/dz
        a1, b1, a2, b2 = ab
        DMv = (np.outer(Xa1 @ v, Dab[0]) + np.outer(Xb1 @ v, Dab[1])
               + np.outer(Xa2 @ v, Dab[2]) + np.outer(Xb2 @ v, Dab[3]))
        if np.any(dsig) or dsh != 0.0:
            Dsig = np.empty((len(dsig), 6))
            Dsig[:, 0:3] = dsig[:, None] * self.n_if
            nR = self.n_if @ dR  # (3 angles, 3)
            Dsig[:, 3:6] = dsig[:, None] * (self.points @ nR.T)
            Gv = self.G @ v                                   # (N, 6): G_i v
            PGv = np.zeros_like(Gv)
            PGv[:, :3] = self.G[:, :3, :3] @ v[:3]            # translational block only
            DMv[:, 0:6] += (a2 - a1) * (PGv.T @ Dsig) + (b2 - b1) * ((Gv - PGv).T @ Dsig)
            DMv[:, 0:6] += np.outer(((a2 - a1) * self.A_head + (b2 - b1) * self.B_head) @ v, Jsh[0:6])
        Jv = Minv @ (Jf6 - DMv)
        JU = R @ Jv[:3]
        JU[:, 3:6] += (dR @ Ub).T
        Jw = Jv[3:]
        J = np.empty((6, NZ))
        J[0:3] = JU
        Ew = np.array([[1.0, sa * tb, ca * tb], [0.0, ca, -sa], [0.0, sa / cb, ca / cb]])
        J[3:6] = Ew @ Jw
        dtt_da = wb[1] * ca - wb[2] * sa
        J[3, 3] += dtt_da * tb
        J[3, 4] += tt / (cb * cb)
        J[4, 3] += -wb[1] * sa - wb[2] * ca
        J[5, 3] += dtt_da / cb
        J[5, 4] += tt * tb / cb
        return J
