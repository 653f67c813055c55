"""Geometry of the two orthogonal camera views.

Lab frame: ``x``, ``y``, ``z`` in metres.  Camera 1 looks along ``-z`` and sees
the x–y plane; camera 2 looks along ``-x`` and sees the y–z plane (the set-up of
Venezian & Khalil, two FLIR Blackfly cameras in the x–y and y–z planes).  The
cameras are modelled as orthographic (telecentric) projections onto their image
planes: a camera keeps the two lab coordinates of its plane and drops the third.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = [
    "CAM1_AXES",
    "CAM2_AXES",
    "helix_axis",
    "project",
    "quantise",
    "projected_axis",
    "axis_from_views",
    "dhelix_axis",
    "daxis_from_views",
]

#: Lab coordinates (indices into ``(x, y, z)``) seen by camera 1: the x–y plane.
CAM1_AXES: tuple[int, int] = (0, 1)
#: Lab coordinates seen by camera 2: the y–z plane.
CAM2_AXES: tuple[int, int] = (1, 2)


def helix_axis(alpha: float, beta: float, gamma: float) -> np.ndarray:
    """Helix axis (body ``e1``) in the lab frame, ``R[:, 0]`` of the plant's orientation
    ``R = Rz(gamma) Ry(beta) Rx(alpha)`` (the tracker needs only this column; the matrix itself
    is :func:`helixplant.model.rotation_zyx`, which the Tracker FMU does not bundle).

    ``R[:, 0] = (cos(beta) cos(gamma), cos(beta) sin(gamma), -sin(beta))``; it does
    not depend on the roll ``alpha`` (rotation about the helix axis itself).

    Parameters
    ----------
    alpha, beta, gamma : float
        Orientation angles [rad], ``R = Rz(gamma) Ry(beta) Rx(alpha)``.

    Returns
    -------
    axis : ndarray, shape (3,)
        Unit vector [1].
    """
    del alpha  # the axis is invariant under roll about itself
    cb = math.cos(beta)
    return np.array([cb * math.cos(gamma), cb * math.sin(gamma), -math.sin(beta)])


def dhelix_axis(alpha: float, beta: float, gamma: float, dangles: np.ndarray) -> np.ndarray:
    """Tangents of :func:`helix_axis` from the angles' tangents.

    Parameters
    ----------
    alpha, beta, gamma : float
        Orientation angles [rad].
    dangles : ndarray, shape (K, 3)
        ``(dalpha, dbeta, dgamma)`` along each of K directions [rad per unit of λ_k].

    Returns
    -------
    ndarray, shape (K, 3)
        ``d R[:, 0]`` [1 per unit of λ_k]: ``(-sb cg db - cb sg dg, -sb sg db + cb cg dg,
        -cb db)`` (independent of the roll).
    """
    del alpha
    cb, sb, cg, sg = math.cos(beta), math.sin(beta), math.cos(gamma), math.sin(gamma)
    d = np.asarray(dangles, dtype=float).reshape(-1, 3)
    db, dg = d[:, 1], d[:, 2]
    return np.stack([-sb * cg * db - cb * sg * dg, -sb * sg * db + cb * cg * dg, -cb * db], axis=1)


def project(point: np.ndarray, axes: Sequence[int]) -> np.ndarray:
    """Orthographic projection of a lab-frame vector onto a camera's image plane.

    Parameters
    ----------
    point : ndarray, shape (3,)
        Lab-frame vector (a position [m] or a direction [1]).
    axes : sequence of 2 int
        The lab coordinates the camera sees (:data:`CAM1_AXES`, :data:`CAM2_AXES`).

    Returns
    -------
    ndarray, shape (2,)
        The two image-plane coordinates, in the units of ``point``.
    """
    return np.asarray(point, dtype=float)[list(axes)]


def quantise(value: np.ndarray, pixel: float) -> np.ndarray:
    """Round image-plane coordinates to the nearest pixel centre.

    The pixel grid is aligned with the lab origin (a pixel centre at 0).  This is
    a mid-tread uniform quantiser with step ``pixel``; for noise much wider than a
    pixel its error is uniform on ``[-pixel/2, pixel/2]`` (variance ``pixel**2/12``).

    Parameters
    ----------
    value : ndarray, shape (n,)
        Coordinates [m].
    pixel : float
        Pixel pitch on the object plane, field of view / resolution [m]; > 0.

    Returns
    -------
    ndarray, shape (n,)
        Quantised coordinates [m].
    """
    return pixel * np.rint(np.asarray(value, dtype=float) / pixel)


def projected_axis(axis: np.ndarray, axes: Sequence[int], noise: np.ndarray) -> np.ndarray:
    """The helix axis as one camera sees it: its projection plus image-plane error.

    The camera sees the projected axis ``p = project(axis)`` (direction and
    foreshortening, i.e. apparent length over body length) and measures
    ``p + noise``.  With ``noise`` isotropic of standard deviation ``s`` per
    component, an axis lying in the image plane (``|p| = 1``) gets an angle error
    of standard deviation ``s`` [rad] and an equal relative error of apparent
    length; an axis seen end-on (``p = 0``) gets a measurement of pure noise,
    as a blob with no clear direction does.

    Parameters
    ----------
    axis : ndarray, shape (3,)
        True unit axis in the lab frame [1].
    axes : sequence of 2 int
        Lab coordinates the camera sees.
    noise : ndarray, shape (2,)
        Error added to the projected axis [1] (``axis_sigma`` times standard normals).

    Returns
    -------
    ndarray, shape (2,)
        Measured projected axis [1].
    """
    return project(axis, axes) + np.asarray(noise, dtype=float)


def axis_from_views(a1: np.ndarray | None, a2: np.ndarray | None,
                    var1: float = 0.0, var2: float = 0.0) -> np.ndarray:
    """Reconstruct the 3D axis direction from the two projected axes.

    Camera 1 gives ``a1 ~ (ax, ay)``, camera 2 gives ``a2 ~ (ay, az)``.  The result
    is ``(a1[0], ay, a2[1])`` normalised, with the shared component fused by
    inverse-variance weighting, ``ay = (a1[1] var2 + a2[0] var1) / (var1 + var2)``
    (the plain mean when both variances are zero).  Using the foreshortened
    projections rather than the two image angles alone keeps the reconstruction
    well posed when the axis lies in the x–z plane, where both viewing planes
    coincide.

    Parameters
    ----------
    a1 : ndarray, shape (2,), or None
        Camera 1 projected axis [1]; None when camera 1 has no frame yet.
    a2 : ndarray, shape (2,), or None
        Camera 2 projected axis [1]; None when camera 2 has no frame yet.
    var1, var2 : float
        Variances of the per-component errors of ``a1`` and ``a2`` [1], >= 0.

    Returns
    -------
    axis : ndarray, shape (3,)
        Unit vector [1]; ``(1, 0, 0)`` when nothing is known.  Components only a
        missing camera could see are 0.
    """
    if a1 is None and a2 is None:
        return np.array([1.0, 0.0, 0.0])
    if a2 is None:
        d = np.array([a1[0], a1[1], 0.0])
    elif a1 is None:
        d = np.array([0.0, a2[0], a2[1]])
    else:
        if var1 + var2 > 0.0:
            ay = (a1[1] * var2 + a2[0] * var1) / (var1 + var2)
        else:
            ay = 0.5 * (a1[1] + a2[0])
        d = np.array([a1[0], ay, a2[1]])
    n = float(np.linalg.norm(d))
    if n == 0.0:
        return np.array([1.0, 0.0, 0.0])
    return d / n


def daxis_from_views(a1: np.ndarray | None, da1: np.ndarray | None,
                     a2: np.ndarray | None, da2: np.ndarray | None,
                     var1: float = 0.0, dvar1: np.ndarray | float = 0.0,
                     var2: float = 0.0, dvar2: np.ndarray | float = 0.0) -> np.ndarray:
    """Tangents of :func:`axis_from_views`, differentiated exactly (the branch it takes).

    Parameters
    ----------
    a1, a2 : ndarray, shape (2,), or None
        The projected axes, as for :func:`axis_from_views` [1].
    da1, da2 : ndarray, shape (K, 2), or None
        Their tangents along K directions [1 per unit of λ_k] (None with a missing view).
    var1, var2 : float
        The variances [1].
    dvar1, dvar2 : float or ndarray, shape (K,)
        Their tangents (non-zero along a direction seeded by an ``axis_sigma``).

    Returns
    -------
    ndarray, shape (K, 3)
        ``d(d/|d|) = (dd - u (u . dd)) / |d|`` with ``u = d/|d|`` and ``dd`` the tangent of the
        unnormalised ``d`` (including the inverse-variance weights' own derivative); 0 on the
        branches that return the constant ``(1, 0, 0)``.
    """
    k = (da1 if da1 is not None else da2).shape[0] if (da1 is not None or da2 is not None) else 0
    if a1 is None and a2 is None:
        return np.zeros((k, 3))
    if a2 is None:
        d = np.array([a1[0], a1[1], 0.0])
        dd = np.column_stack([da1[:, 0], da1[:, 1], np.zeros(k)])
    elif a1 is None:
        d = np.array([0.0, a2[0], a2[1]])
        dd = np.column_stack([np.zeros(k), da2[:, 0], da2[:, 1]])
    else:
        s = var1 + var2
        if s > 0.0:
            ay = (a1[1] * var2 + a2[0] * var1) / s
            day = (da1[:, 1] * var2 + a1[1] * dvar2 + da2[:, 0] * var1 + a2[0] * dvar1
                   - ay * (dvar1 + dvar2)) / s
        else:
            ay = 0.5 * (a1[1] + a2[0])
            day = 0.5 * (da1[:, 1] + da2[:, 0])
        d = np.array([a1[0], ay, a2[1]])
        dd = np.column_stack([da1[:, 0], day, da2[:, 1]])
    n = float(np.linalg.norm(d))
    if n == 0.0:
        return np.zeros((k, 3))
    u = d / n
    return (dd - np.outer(dd @ u, u)) / n
