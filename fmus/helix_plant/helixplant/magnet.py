"""Point-dipole field of the actuator magnet, and the force and torque on the robot.

Eq. 2: B(p) = μ0/(4π‖p‖³) (3 p̂p̂ᵀ − I) M, with p the vector from the actuator
magnet to the robot's head.  Eq. 1: F = (m·∇)B, τ = m × B.  Every function
returns the exact partial derivatives the sensitivity ODE needs (derived by
hand; checked against finite differences in the tests).
"""
from __future__ import annotations

import numpy as np

__all__ = ["MU0", "K_MU", "field", "field_and_jacobians", "force", "force_and_jacobians",
           "rotation_matrix_axis_angle", "left_jacobian_so3", "h_matrix"]

MU0 = 4e-7 * np.pi
K_MU = MU0 / (4 * np.pi)  # = 1e-7 T m / A


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, None] * b[None, :]


def h_matrix(p: np.ndarray) -> np.ndarray:
    """H = 3 p̂p̂ᵀ − I (Eq. 2–3)."""
    ph = p / np.linalg.norm(p)
    return 3 * _outer(ph, ph) - np.eye(3)


def field(p: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Dipole field B [T] at offset ``p`` [m] of a dipole ``M`` [A m^2]."""
    r2 = p @ p
    r = np.sqrt(r2)
    return K_MU * (3 * (M @ p) * p / r**5 - M / r**3)


def field_and_jacobians(p: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B, ∂B/∂p (the field gradient, G_ij = ∂B_i/∂p_j) and ∂B/∂M.

    ∂B/∂p = μ0/(4π) [3 (p Mᵀ + M pᵀ + (M·p) I)/r⁵ − 15 (M·p) p pᵀ / r⁷]
    ∂B/∂M = μ0/(4π) [3 p pᵀ / r⁵ − I / r³]
    """
    r2 = p @ p
    r = np.sqrt(r2)
    r3, r5, r7 = r * r2, r2 * r2 * r, r2 * r2 * r2 * r
    Mp = M @ p
    B = K_MU * (3 * Mp * p / r5 - M / r3)
    ppT = _outer(p, p)
    dB_dp = K_MU * (3 * (_outer(p, M) + _outer(M, p) + Mp * np.eye(3)) / r5 - 15 * Mp * ppT / r7)
    dB_dM = K_MU * (3 * ppT / r5 - np.eye(3) / r3)
    return B, dB_dp, dB_dM


def force(p: np.ndarray, M: np.ndarray, m: np.ndarray) -> np.ndarray:
    """F = (m·∇)B = ∇(m·B) [N] on a dipole m at offset p (brief §4)."""
    r2 = p @ p
    r = np.sqrt(r2)
    Mp, mp, Mm = M @ p, m @ p, M @ m
    k = 3 * K_MU
    return k * ((Mp * m + mp * M + Mm * p) / r**5 - 5 * Mp * mp * p / r**7)


def force_and_jacobians(p: np.ndarray, M: np.ndarray, m: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F and its partials ∂F/∂p (the Hessian of m·B), ∂F/∂M, ∂F/∂m.

    With k = 3μ0/(4π), F = k [((M·p) m + (m·p) M + (M·m) p)/r⁵ − 5 (M·p)(m·p) p / r⁷]:
    ∂F/∂p = k [(m Mᵀ + M mᵀ + (M·m) I)/r⁵
               − 5 ((M·p) m + (m·p) M + (M·m) p) pᵀ / r⁷
               − 5 (p ((m·p) Mᵀ + (M·p) mᵀ) + (M·p)(m·p) I) / r⁷
               + 35 (M·p)(m·p) p pᵀ / r⁹]
    ∂F/∂M = k [(m pᵀ + (m·p) I + p mᵀ)/r⁵ − 5 (m·p) p pᵀ / r⁷]   (and M <-> m for ∂F/∂m)
    """
    r2 = p @ p
    r = np.sqrt(r2)
    r5 = r2 * r2 * r
    r7 = r5 * r2
    r9 = r7 * r2
    Mp, mp, Mm = M @ p, m @ p, M @ m
    k = 3 * K_MU
    lin = Mp * m + mp * M + Mm * p
    F = k * (lin / r5 - 5 * Mp * mp * p / r7)
    I = np.eye(3)
    ppT = _outer(p, p)
    dF_dp = k * ((_outer(m, M) + _outer(M, m) + Mm * I) / r5
                 - 5 * _outer(lin, p) / r7
                 - 5 * (_outer(p, mp * M + Mp * m) + Mp * mp * I) / r7
                 + 35 * Mp * mp * ppT / r9)
    dF_dM = k * ((_outer(m, p) + mp * I + _outer(p, m)) / r5 - 5 * mp * ppT / r7)
    dF_dm = k * ((_outer(M, p) + Mp * I + _outer(p, M)) / r5 - 5 * Mp * ppT / r7)
    return F, dF_dp, dF_dM, dF_dm


def rotation_matrix_axis_angle(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([φ]x), the rotation by |φ| about φ/|φ|."""
    th = float(np.sqrt(phi @ phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(th) / th * K + (1 - np.cos(th)) / th**2 * K @ K


def left_jacobian_so3(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(φ) of SO(3): d(exp([φ]x) v)/dφ = −[exp([φ]x) v]x J_l(φ)."""
    th = float(np.sqrt(phi @ phi))
    K = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if th < 1e-5:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * K @ K
