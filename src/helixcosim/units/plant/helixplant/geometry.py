"""Helix and head geometry, discretised along the arc length (paper Fig. 1a).

Body frame: the helix axis is e1; the centre line starts at the origin of the
*geometric* frame and runs to ``L`` along e1.  Everything the dynamics uses is
then expressed relative to the centre of mass (CoM), which is the origin of the
body frame of the state (paper: the state is the position of the CoM).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["HelixGeometry", "Discretisation", "discretise"]


@dataclass(frozen=True)
class HelixGeometry:
    """Geometric and material parameters of the helical robot (SI units).

    Attributes
    ----------
    length : float
        Axial length of the helix L [m] (paper: 11.7 mm).
    pitch : float
        Pitch λ [m] (3 mm).
    helix_radius : float
        Centre-line radius R [m]; the paper's helix diameter d_r = 1.2 mm is
        taken as the centre-line diameter, R = 0.6 mm.
    filament_radius : float
        Filament radius a [m] (d_t = 0.12 mm, a = 0.06 mm).
    handedness : int
        +1 right-handed, -1 left-handed.
    head_radius : float
        Radius of the sphere of equal volume that models the 1 mm x 1 mm NdFeB
        disk head [m] (0.572 mm).
    head_position : float
        Axial coordinate of the head centre in the geometric frame [m]; the
        default puts the head one head radius beyond the tail's end (x = L),
        touching it: a right-handed helix driven by a field turning about +e1
        swims along +e1, so the head leads, as in the paper's experiments
        ("the magnetic head reaches the interface ... when the helical body is
        completely immersed", Fig. 8).  A negative value behind x = 0 puts the
        head at the trailing end.
    rho_head : float
        Head density [kg/m^3] (sintered NdFeB, 7500).
    rho_tail : float
        Helix material density [kg/m^3] (photopolymer resin, 1200; the paper does
        not give it).
    moment_direction : tuple of float
        Direction of the head's dipole moment in the body frame (unit vector
        perpendicular to the axis; default e2).
    """

    length: float = 11.7e-3
    pitch: float = 3.0e-3
    helix_radius: float = 0.6e-3
    filament_radius: float = 0.06e-3
    handedness: int = 1
    head_radius: float = 0.5715e-3
    head_position: float = 12.2715e-3  # L + head_radius: the head leads
    rho_head: float = 7500.0
    rho_tail: float = 1200.0
    moment_direction: tuple[float, float, float] = (0.0, 1.0, 0.0)

    def problems(self) -> list[str]:
        """Return the list of invalid values (empty when the geometry is valid)."""
        out = []
        for name in ("length", "pitch", "helix_radius", "filament_radius", "head_radius",
                     "rho_head", "rho_tail"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                out.append(f"{name} = {val!r} must be a positive finite number")
        if self.handedness not in (1, -1):
            out.append(f"handedness = {self.handedness!r} must be +1 or -1")
        if not np.isfinite(self.head_position):
            out.append(f"head_position = {self.head_position!r} must be finite")
        if not out and self.filament_radius >= self.helix_radius:
            out.append(f"filament_radius = {self.filament_radius!r} must be smaller than "
                       f"helix_radius = {self.helix_radius!r}")
        if not out and self.pitch < 2 * self.filament_radius:
            out.append(f"pitch = {self.pitch!r} must be at least 2 filament_radius = "
                       f"{2 * self.filament_radius!r} (adjacent turns would interpenetrate)")
        md = np.asarray(self.moment_direction, float)
        if md.shape != (3,) or not np.all(np.isfinite(md)) or np.linalg.norm(md) == 0:
            out.append(f"moment_direction = {self.moment_direction!r} must be a non-zero 3-vector")
        return out

    @property
    def pitch_angle(self) -> float:
        """θ = atan(2πR/λ) [rad], the angle between the filament and the axis."""
        return float(np.arctan2(2 * np.pi * self.helix_radius, self.pitch))

    @property
    def turns(self) -> float:
        return self.length / self.pitch

    @property
    def contour_length(self) -> float:
        """ℓ = L / cos θ [m]."""
        return self.length / np.cos(self.pitch_angle)


@dataclass(frozen=True)
class Discretisation:
    """The discretised robot, in the body frame centred at the CoM.

    Attributes
    ----------
    s : ndarray, shape (N,)
        Arc length of each segment midpoint [m].
    ds : float
        Segment length [m].
    points : ndarray, shape (N, 3)
        Segment midpoints relative to the CoM [m].
    tangent, normal, binormal : ndarray, shape (N, 3)
        Frenet–Serret frame of each segment.
    head : ndarray, shape (3,)
        Head centre relative to the CoM [m].
    cov : ndarray, shape (3,)
        Centre of volume relative to the CoM [m].
    com_geometric : ndarray, shape (3,)
        CoM in the geometric frame (helix starts at the origin) [m].
    volume, mass : float
        Total volume [m^3] and mass [kg].
    """

    s: np.ndarray
    ds: float
    points: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    binormal: np.ndarray
    head: np.ndarray
    cov: np.ndarray
    com_geometric: np.ndarray
    volume: float
    mass: float
    moment_direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))


def centre_line(geom: HelixGeometry, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre line P(φ) and its Frenet–Serret frame in the geometric frame.

    P(φ) = (λφ/2π, R cos φ, χ R sin φ), χ the handedness.

    Returns
    -------
    points, tangent, normal, binormal : ndarray, shape (N, 3)
    """
    R, chi = geom.helix_radius, geom.handedness
    c = geom.pitch / (2 * np.pi)
    norm = np.hypot(c, R)
    cphi, sphi = np.cos(phi), np.sin(phi)
    points = np.stack([c * phi, R * cphi, chi * R * sphi], axis=1)
    tangent = np.stack([np.full_like(phi, c), -R * sphi, chi * R * cphi], axis=1) / norm
    normal = np.stack([np.zeros_like(phi), -cphi, -chi * sphi], axis=1)
    binormal = np.cross(tangent, normal)
    return points, tangent, normal, binormal


def discretise(geom: HelixGeometry, n_segments: int) -> Discretisation:
    """Discretise the helix into ``n_segments`` equal arc-length segments (midpoint rule).

    The midpoint rule in φ is used because the speed |dP/dφ| is constant: for a
    whole number of turns it integrates the periodic RFT integrands spectrally.
    """
    if not isinstance(n_segments, (int, np.integer)) or n_segments < 4:
        raise ValueError(f"n_segments = {n_segments!r} must be an integer >= 4")
    problems = geom.problems()
    if problems:
        raise ValueError("; ".join(problems))
    phi_total = 2 * np.pi * geom.turns
    dphi = phi_total / n_segments
    phi = (np.arange(n_segments) + 0.5) * dphi
    pts, t, n, b = centre_line(geom, phi)
    ds = geom.contour_length / n_segments
    s = (np.arange(n_segments) + 0.5) * ds

    v_tail = np.pi * geom.filament_radius**2 * geom.contour_length
    v_head = 4.0 / 3.0 * np.pi * geom.head_radius**3
    head_geo = np.array([geom.head_position, 0.0, 0.0])
    tail_centroid = pts.mean(axis=0)
    m_tail, m_head = geom.rho_tail * v_tail, geom.rho_head * v_head
    com = (m_tail * tail_centroid + m_head * head_geo) / (m_tail + m_head)
    cov = (v_tail * tail_centroid + v_head * head_geo) / (v_tail + v_head)
    md = np.asarray(geom.moment_direction, float)
    md = md / np.linalg.norm(md)
    return Discretisation(
        s=s, ds=ds, points=pts - com, tangent=t, normal=n, binormal=b,
        head=head_geo - com, cov=cov - com, com_geometric=com,
        volume=v_tail + v_head, mass=m_tail + m_head, moment_direction=md,
    )
