"""Point-dipole field of the actuator magnet and the rotation-axis map of Eq. 3.

Conventions: the magnet, a point dipole of moment ``M`` [A m²], sits
at the origin of the vector ``r`` [m] that points from the magnet to the field
point.  With ``r̂ = r / ‖r‖`` and ``H = 3 r̂ r̂ᵀ − I``::

    B(r) = μ0 / (4π ‖r‖³) · H M                                    (Eq. 2)

If the magnet spins about the unit axis ``Ω̂_act`` (``M ⊥ Ω̂_act``), the field
at ``r`` stays perpendicular to ``H⁻¹ Ω̂_act`` and turns about it in the positive
(right-hand) sense, because ``B × Ḃ = det(H) ‖M‖² H⁻¹ Ω̂_act`` and
``det H = 2 > 0``.  Conversely, to make the field at ``r`` turn about a wanted
unit axis ``ω̂_h`` the magnet must spin about ``Ω̂_act = H ω̂_h / ‖H ω̂_h‖``
(Eq. 3, Mahoney & Abbott 2014).  Two special positions:

* axial (``Ω̂_act ∥ r̂``): ``H⁻¹ Ω̂ = Ω̂ / 2`` — the field turns with the magnet,
  at a uniform rate, with magnitude ``μ0 ‖M‖ / (4π ‖r‖³)``;
* radial (``Ω̂_act ⊥ r̂``): ``H⁻¹ Ω̂ = −Ω̂`` — the field turns in the *opposite*
  sense, at a non-uniform rate, between 1× and 2× that magnitude.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MU0",
    "DipoleGeometryError",
    "unit",
    "h_matrix",
    "h_inverse",
    "dipole_field",
    "spin_axis_for_field_axis",
    "field_axis_for_spin_axis",
    "rodrigues",
    "perpendicular_unit",
]

#: vacuum permeability [T m / A] (CODATA 2018; the SI-2019 value differs by < 1e-9)
MU0: float = 1.25663706212e-6

_TINY = 1e-300


# kept: the RpmActuator FMU bundles only rpmactuator, so norm3, cross3 and rodrigues cannot use the
# plant's helixplant.kernels (cross, and rodrigues, the C hp_rodrigues, a matrix rather than a
# rotated vector); see helixcosim.cosim.build.FMUS
def norm3(a: NDArray[np.float64]) -> float:
    """``float(np.linalg.norm(a))`` of a 1-D float array, without its overhead.

    For such an array ``np.linalg.norm`` computes ``sqrt(x.dot(x))`` with
    ``x = a.ravel(order="K")``; so does this (the same numbers bit for bit).
    """
    x = a.ravel(order="K")
    return math.sqrt(x.dot(x))


def cross3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a × b`` for 3-vectors: the products and differences of ``np.cross`` (the same
    numbers bit for bit), in plain floats (``np.cross`` is slow for single vectors)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


class DipoleGeometryError(ValueError):
    """A vector that must have a direction (a distance, an axis) is zero or not finite."""


def unit(v: ArrayLike, name: str = "vector") -> NDArray[np.float64]:
    """Return ``v / ‖v‖``.

    Parameters
    ----------
    v : array_like, shape (3,)
        Any non-zero finite vector.
    name : str
        Name used in the error message.

    Returns
    -------
    ndarray, shape (3,)

    Raises
    ------
    DipoleGeometryError
        If ``v`` is zero or not finite.
    """
    a = np.asarray(v, dtype=float).reshape(3)
    n = norm3(a)
    if not (math.isfinite(n) and n > _TINY):
        raise DipoleGeometryError(f"{name} = {a.tolist()!r} has no direction (norm {n!r})")
    return a / n


def h_matrix(r: ArrayLike) -> NDArray[np.float64]:
    """``H = 3 r̂ r̂ᵀ − I`` for the magnet-to-point vector ``r``.

    Parameters
    ----------
    r : array_like, shape (3,)
        Vector from the magnet to the field point [m] (only its direction matters).

    Returns
    -------
    ndarray, shape (3, 3)
        Symmetric, eigenvalues (2, −1, −1), ``det H = 2``.
    """
    rh = unit(r, "r")
    return 3.0 * np.outer(rh, rh) - np.eye(3)


def h_inverse(r: ArrayLike) -> NDArray[np.float64]:
    """``H⁻¹ = (3 r̂ r̂ᵀ − 2 I) / 2``.

    Parameters
    ----------
    r : array_like, shape (3,)
        Vector from the magnet to the field point [m].

    Returns
    -------
    ndarray, shape (3, 3)
    """
    rh = unit(r, "r")
    return (3.0 * np.outer(rh, rh) - 2.0 * np.eye(3)) / 2.0


def dipole_field(moment: ArrayLike, r: ArrayLike) -> NDArray[np.float64]:
    """Field of a point dipole (Eq. 2).

    Parameters
    ----------
    moment : array_like, shape (3,) or (n, 3)
        Dipole moment ``M`` [A m²].
    r : array_like, shape (3,) or (n, 3)
        Vector from the dipole to the field point [m], non-zero.

    Returns
    -------
    ndarray, shape (3,) or (n, 3)
        ``B = μ0 / (4π ‖r‖³) (3 r̂ (r̂·M) − M)`` [T].
    """
    m = np.asarray(moment, dtype=float)
    rr = np.asarray(r, dtype=float)
    dist = np.linalg.norm(rr, axis=-1, keepdims=True)
    if not np.all(np.isfinite(dist)) or np.any(dist <= _TINY):
        raise DipoleGeometryError(f"r = {rr.tolist()!r}: the field point coincides with the dipole")
    rh = rr / dist
    proj = np.sum(rh * m, axis=-1, keepdims=True)
    return MU0 / (4.0 * math.pi * dist**3) * (3.0 * rh * proj - m)


def spin_axis_for_field_axis(r: ArrayLike, field_axis: ArrayLike) -> NDArray[np.float64]:
    """Magnet spin axis that makes the field at ``r`` turn about ``field_axis`` (Eq. 3).

    Parameters
    ----------
    r : array_like, shape (3,)
        Vector from the magnet to the target point [m].
    field_axis : array_like, shape (3,)
        Wanted rotation axis ``ω̂_h`` of the field at the target (any length > 0).

    Returns
    -------
    ndarray, shape (3,)
        ``Ω̂_act = H ω̂_h / ‖H ω̂_h‖``; the field then turns about ``+ω̂_h`` in
        the right-hand sense when the magnet spins positively about ``Ω̂_act``.
    """
    w = unit(field_axis, "field_axis")
    return unit(h_matrix(r) @ w, "H @ field_axis")


def field_axis_for_spin_axis(r: ArrayLike, spin_axis: ArrayLike) -> NDArray[np.float64]:
    """Rotation axis of the field at ``r`` for a magnet spinning about ``spin_axis``.

    Parameters
    ----------
    r : array_like, shape (3,)
        Vector from the magnet to the field point [m].
    spin_axis : array_like, shape (3,)
        Magnet spin axis ``Ω̂_act`` (any length > 0).

    Returns
    -------
    ndarray, shape (3,)
        ``ω̂_h = H⁻¹ Ω̂_act / ‖H⁻¹ Ω̂_act‖`` (the field turns positively about it).
    """
    s = unit(spin_axis, "spin_axis")
    return unit(h_inverse(r) @ s, "H^-1 @ spin_axis")


# kept: the RpmActuator FMU bundles only rpmactuator (the plant's Rodrigues is its C kernel)
def rodrigues(v: ArrayLike, rotvec: ArrayLike) -> NDArray[np.float64]:
    """Rotate ``v`` about ``rotvec`` by the angle ``‖rotvec‖`` (right-hand rule).

    Parameters
    ----------
    v : array_like, shape (3,)
    rotvec : array_like, shape (3,)
        Rotation vector [rad]; zero leaves ``v`` unchanged.

    Returns
    -------
    ndarray, shape (3,)
        ``v cos θ + (k × v) sin θ + k (k·v)(1 − cos θ)``, ``k = rotvec/θ``.
    """
    vv = np.asarray(v, dtype=float).reshape(3)
    rv = np.asarray(rotvec, dtype=float).reshape(3)
    th = norm3(rv)
    if th == 0.0:
        return vv.copy()
    k = rv / th
    c, s = math.cos(th), math.sin(th)
    return vv * c + cross3(k, vv) * s + k * float(k @ vv) * (1.0 - c)


def perpendicular_unit(axis: ArrayLike,
                       preferred: tuple[ArrayLike, ...] = ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0))
                       ) -> NDArray[np.float64]:
    """A unit vector perpendicular to ``axis``, taken from the first usable ``preferred``.

    Parameters
    ----------
    axis : array_like, shape (3,)
        Non-zero vector.
    preferred : tuple of array_like, each shape (3,)
        Candidates; the first whose component perpendicular to ``axis`` has a
        norm above 1e-6 (relative) is projected and normalised.

    Returns
    -------
    ndarray, shape (3,)
    """
    a = unit(axis, "axis")
    for c in (*preferred, (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)):
        cc = np.asarray(c, dtype=float).reshape(3)
        nc = float(np.linalg.norm(cc))
        if nc == 0.0:
            continue
        perp = cc / nc - a * float(a @ cc) / nc
        if float(np.linalg.norm(perp)) > 1e-6:
            return unit(perp)
    raise DipoleGeometryError(f"no perpendicular found for axis {a.tolist()!r}")  # unreachable
