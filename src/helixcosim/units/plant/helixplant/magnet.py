"""Point-dipole field of the actuator magnet, and the force and torque on the robot.

Eq. 2: B(p) = μ0/(4π‖p‖³) (3 p̂p̂ᵀ − I) M, with p the vector from the actuator
magnet to the robot's head.  Eq. 1: F = (m·∇)B, τ = m × B.  Every function
returns the exact partial derivatives the sensitivity ODE needs (derived by
hand; checked against finite differences in the tests).
"""
from __future__ import annotations

import numpy as np

__all__ = ["MU0", "K_MU", "field", "field_and_jacobians", "force", "force_and_jacobians",
           "rotation_matrix_axis_angle", "left_jacobian_so3"]

from . import kernels as _K

MU0 = 4e-7 * np.pi
K_MU = MU0 / (4 * np.pi)  # = 1e-7 T m / A


def _c(v):
    return np.ascontiguousarray(v, dtype=float)


def field(p: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Dipole field B [T] at offset ``p`` [m] of a dipole ``M`` [A m^2] (Eq. 2)."""
    return _K.dipole_field(_c(p), _c(M), False)[0]


def field_and_jacobians(p: np.ndarray, M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B, ∂B/∂p (the field gradient, G_ij = ∂B_i/∂p_j) and ∂B/∂M.

    ∂B/∂p = μ0/(4π) [3 (p Mᵀ + M pᵀ + (M·p) I)/r⁵ − 15 (M·p) p pᵀ / r⁷]
    ∂B/∂M = μ0/(4π) [3 p pᵀ / r⁵ − I / r³]
    """
    return _K.dipole_field(_c(p), _c(M), True)


def force(p: np.ndarray, M: np.ndarray, m: np.ndarray) -> np.ndarray:
    """F = (m·∇)B = ∇(m·B) [N] on a dipole m at offset p (Eq. 1)."""
    return _K.dipole_force(_c(p), _c(M), _c(m), False)[0]


def force_and_jacobians(p: np.ndarray, M: np.ndarray, m: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """F and its partials ∂F/∂p (the Hessian of m·B), ∂F/∂M, ∂F/∂m (see
    :func:`helixplant.kernels.dipole_force` for the formulas)."""
    return _K.dipole_force(_c(p), _c(M), _c(m), True)


def rotation_matrix_axis_angle(phi: np.ndarray) -> np.ndarray:
    """Rodrigues: exp([φ]x), the rotation by |φ| about φ/|φ|."""
    return _K.rodrigues(_c(phi))


def left_jacobian_so3(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(φ) of SO(3): d(exp([φ]x) v)/dφ = −[exp([φ]x) v]x J_l(φ)."""
    return _K.left_jacobian(_c(phi))
