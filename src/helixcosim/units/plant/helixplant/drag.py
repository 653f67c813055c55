"""Resistive force theory: local drag coefficients, resistance matrices, closed forms.

Resistance matrices map the rigid-body velocity (U, ω) of the robot (about a
reference point) to the drag force and torque the fluid exerts, with a minus
sign: (F, τ)_visc = −M (U, ω)  (paper Eqs. 6–7).  All coefficients here are
*per unit viscosity* (they are proportional to η for a Newtonian fluid), so a
medium scales them by its viscosity.
"""
from __future__ import annotations

import numpy as np

from .geometry import Discretisation, HelixGeometry
from .kernels import skew  # re-exported: [v]x, the package's one implementation

__all__ = [
    "COEFFICIENT_MODELS", "local_coefficients", "skew", "segment_matrices",
    "head_matrices", "purcell_abd",
]

COEFFICIENT_MODELS = {0: "lighthill", 1: "gray_hancock"}


def local_coefficients(geom: HelixGeometry, model: str = "lighthill", eta: float = 1.0) -> tuple[float, float]:
    """Local tangential and normal drag coefficients (C_t, C_n) [N s/m^2].

    Lighthill (1976): C_t = 2πη / ln(2q/a), C_n = 4πη / (ln(2q/a) + 1/2),
    q = 0.09 Λ, Λ = λ / cos θ.
    Gray & Hancock (1955): C_t = 2πη / (ln(2λ/a) − 1/2), C_n = 4πη / (ln(2λ/a) + 1/2).
    """
    a, lam = geom.filament_radius, geom.pitch
    if model == "lighthill":
        q = 0.09 * lam / np.cos(geom.pitch_angle)
        lg = np.log(2 * q / a)
        ct, cn = 2 * np.pi * eta / lg, 4 * np.pi * eta / (lg + 0.5)
    elif model == "gray_hancock":
        lg = np.log(2 * lam / a)
        ct, cn = 2 * np.pi * eta / (lg - 0.5), 4 * np.pi * eta / (lg + 0.5)
    else:
        raise ValueError(f"drag coefficient model {model!r} is not one of "
                         f"{sorted(COEFFICIENT_MODELS.values())}")
    if not (ct > 0 and cn > 0):
        raise ValueError(f"drag coefficients C_t = {ct!r}, C_n = {cn!r} are not positive for "
                         f"this geometry (filament too thick for RFT: a = {a!r} m)")
    return float(ct), float(cn)


def segment_matrices(disc: Discretisation, ct: float, cn: float,
                     origin: np.ndarray | None = None) -> np.ndarray:
    """Per-segment 6x6 resistance contributions (Eq. 6), body frame.

    Segment i at r_i (relative to ``origin``, default the CoM) with tangent t_i
    and local resistance K_i = C_t t tᵀ + C_n (I − t tᵀ) contributes
    ds [[K, −K S], [S K, −S K S]], S = [r_i]x.

    Returns
    -------
    G : ndarray, shape (N, 6, 6)
    """
    r = disc.points if origin is None else disc.points + 0.0 - origin
    t = disc.tangent
    tt = t[:, :, None] * t[:, None, :]
    K = ct * tt + cn * (np.eye(3) - tt)
    S = skew(r)
    KS = K @ S
    G = np.empty((len(r), 6, 6))
    G[:, :3, :3] = K
    G[:, :3, 3:] = -KS
    G[:, 3:, :3] = S @ K
    G[:, 3:, 3:] = -S @ KS
    return G * disc.ds


def head_matrices(disc: Discretisation, radius: float) -> np.ndarray:
    """Head resistance per unit viscosity about the CoM, body frame.

    The head is a sphere (equal volume to the 1 mm x 1 mm disk): translational
    drag 6πr, rotational 8πr³ (Stokes' sphere).  At offset h from the CoM:
    [[a I, −a H], [a H, −a H H + d I]], H = [h]x.

    Returns
    -------
    M0 : ndarray, shape (6, 6)
    """
    a = 6 * np.pi * radius
    d = 8 * np.pi * radius**3
    H = skew(disc.head)
    M = np.zeros((6, 6))
    M[:3, :3] = a * np.eye(3)
    M[:3, 3:] = -a * H
    M[3:, :3] = a * H
    M[3:, 3:] = -a * H @ H + d * np.eye(3)
    return M


def purcell_abd(geom: HelixGeometry, ct: float, cn: float) -> tuple[float, float, float]:
    """Purcell's closed-form axial propulsion coefficients (resistive-force theory).

    A = ℓ (C_n sin²θ + C_t cos²θ), B = ℓ R (C_n − C_t) sin θ cos θ,
    D = ℓ R² (C_n cos²θ + C_t sin²θ); exact for a whole number of turns.
    The sign of B returned here is the magnitude; the discretised matrix's
    coupling has sign −handedness in this module's convention.
    """
    th = geom.pitch_angle
    ell, R = geom.contour_length, geom.helix_radius
    s, c = np.sin(th), np.cos(th)
    A = ell * (cn * s**2 + ct * c**2)
    B = ell * R * (cn - ct) * s * c
    D = ell * R**2 * (cn * c**2 + ct * s**2)
    return float(A), float(B), float(D)
