"""The reference path a controller follows, its nearest-point projection, and ControllerError.

A path is horizontal (in the x-y plane, at the depth ``z_ref``) and made of *pieces*
(:class:`Segment`, :class:`Arc`, :class:`Sine`), built by :func:`make_path` from a controller's
parameters:

* ``ref_kind = 0``: the straight line y = y_ref along +x;
* ``ref_kind = 1``: the sine y = y_ref + A sin(2π (x − x_start) / Λ);
* ``ref_kind = 2``: a turn: the line y = y_ref up to x = x_start, an arc of signed radius
  ``radius`` [m] (> 0 turns left, towards +y) through the angle ``sweep`` [rad], and the
  straight line along its end tangent;
* ``ref_kind = 3``: a waypoint polyline ``waypoints = "x0 y0, x1 y1, ..."`` [m] (shifted by
  y_ref in y), its first segment extended backwards and its last forwards.  A corner is a
  zero-radius arc about the waypoint: outside the corner the nearest point is the waypoint
  and the path's heading turns with the direction to the robot, inside it the nearest point
  switches from one segment to the next on the bisector.

:func:`project` finds the nearest point of the path to a horizontal position and returns the
errors in the path frame (:class:`Projection`): the cross-track error e_n (along the horizontal
normal, positive to the left of the tangent), the path's heading (the tangent's yaw) and their
exact derivatives with respect to the position.  Given the previous projection, it searches
only that piece and the next two (progress is monotone: it never returns to an earlier piece,
e.g. at a corner).  :func:`project_many` does this along a whole run.

:func:`reference` (y_ref(x), z_ref and the heading over x) is kept for the straight line and
the sine.  :class:`ControllerError` is the error of every closed-loop control module, defined
here because this module is the one all the others import.  All are re-exported by
:mod:`helixcosim.control.controllers`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["ControllerError", "reference", "Segment", "Arc", "Sine", "RefPath", "Projection",
           "make_path", "path_from_ref", "parse_waypoints", "project", "project_many", "path_points",
           "wrap_angle", "PATH_KINDS"]

#: the path kinds (``ref_kind``)
PATH_KINDS = {0: "line", 1: "sine", 2: "arc", 3: "waypoints"}


class ControllerError(ValueError):
    """A controller that cannot be used; the message names the controller and the value."""


def wrap_angle(a):
    """``a`` [rad] (a float or an array) wrapped into [−π, π)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def reference(x: np.ndarray | float, kind: int = 0, y0: float = 0.0, z_ref: float = 0.0,
              amplitude: float = 0.0, wavelength: float = 0.05, x_start: float = 0.0):
    """The reference path y_ref(x), z_ref and its heading, over x (lines and sines only).

    Parameters
    ----------
    x : float or ndarray, shape (n,)
        Position along the path [m].
    kind : int
        0 straight line y = y0; 1 sine y = y0 + A sin(2π (x - x_start) / Λ).
    y0, z_ref, amplitude, wavelength, x_start : float
        [m].

    Returns
    -------
    y_ref, z_ref, heading : float or ndarray, shape (n,)
        [m], [m], yaw of the path atan(dy_ref/dx) [rad].
    """
    x = np.asarray(x, float)
    if kind == 0:
        y = np.full_like(x, y0)
        slope = np.zeros_like(x)
    elif kind == 1:
        k = 2 * np.pi / wavelength
        y = y0 + amplitude * np.sin(k * (x - x_start))
        slope = amplitude * k * np.cos(k * (x - x_start))
    else:
        raise ControllerError(f"ref_kind = {kind!r}: reference(x) is defined for 0 (line) or 1 (sine); "
                              "use project() for arcs and waypoints")
    out = (y, np.full_like(x, z_ref), np.arctan(slope))
    return tuple(float(v) for v in out) if out[0].ndim == 0 else out


# ------------------------------------------------------------------ pieces
@dataclass(frozen=True)
class Segment:
    """The segment from ``p0`` to ``p1`` [m] (2-vectors); ``back`` / ``fwd``: extended beyond
    ``p0`` backwards / beyond ``p1`` forwards (the ends of a path)."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    back: bool = False
    fwd: bool = False

    # computed on first use and kept (the segment is frozen; a controller projects onto it every step)
    @cached_property
    def direction(self) -> tuple[float, float]:
        """The unit vector from ``p0`` to ``p1`` [1]."""
        dx, dy = self.p1[0] - self.p0[0], self.p1[1] - self.p0[1]
        n = math.hypot(dx, dy)
        return (dx / n, dy / n)

    @cached_property
    def length(self) -> float:
        """|p1 - p0| [m]."""
        return math.hypot(self.p1[0] - self.p0[0], self.p1[1] - self.p0[1])


@dataclass(frozen=True)
class Arc:
    """An arc about ``centre`` [m] of radius ``radius`` ≥ 0 [m] (0: a polyline's corner),
    turning left (``sense`` = +1) or right (−1) from the polar angle ``phi0`` [rad] of its
    start point through ``sweep`` ∈ (0, π) [rad]; its heading at polar angle φ is φ + sense π/2."""

    centre: tuple[float, float]
    radius: float
    sense: float
    phi0: float
    sweep: float


@dataclass(frozen=True)
class Sine:
    """y = y0 + amplitude sin(2π (x − x_start) / wavelength) for every x [m]."""

    y0: float
    amplitude: float
    wavelength: float
    x_start: float


@dataclass(frozen=True)
class RefPath:
    """A path: its pieces, the arc length at each piece's start [m] (the sine's: x), z_ref [m]
    and the kind (:data:`PATH_KINDS`)."""

    pieces: tuple
    s_start: tuple[float, ...]
    z_ref: float = 0.0
    kind: int = 0


@dataclass(frozen=True)
class Projection:
    """The nearest point of a path to a horizontal position (x, y), and the errors there.

    Attributes
    ----------
    piece : int
        Index of the piece the nearest point is on.
    u : float
        Its parameter on the piece: distance from the segment's start [m], angle from the
        arc's start [rad], or x [m] on the sine.
    s : float
        Progress along the path [m]: arc length (the sine's: the nearest point's x).
    foot : tuple of float
        The nearest point (x, y) [m].
    e_n : float
        Cross-track error: (position − foot) · normal [m], the normal (−sin h, cos h) horizontal
        and to the left of the tangent.
    heading : float
        The path's tangent yaw h at the nearest point [rad].
    normal : tuple of float
        (−sin h, cos h): also ∂e_n/∂(x, y) [1].
    dheading : tuple of float
        ∂h/∂(x, y) [rad/m] (κ t / (1 − κ e_n), κ the curvature; 0 where the foot is held at a
        piece's end).
    clamped : bool
        The foot is held at an end of the piece (the derivative of that branch).
    """

    piece: int
    u: float
    s: float
    foot: tuple[float, float]
    e_n: float
    heading: float
    normal: tuple[float, float]
    dheading: tuple[float, float]
    clamped: bool = False

    def distance(self, x: float, y: float) -> float:
        return math.hypot(x - self.foot[0], y - self.foot[1])


def _segment_projection(seg: Segment, i: int, s0: float, x: float, y: float) -> Projection:
    dx, dy = seg.direction
    L = seg.length
    t = (x - seg.p0[0]) * dx + (y - seg.p0[1]) * dy
    clamped = False
    if t < 0.0 and not seg.back:
        t, foot, clamped = 0.0, seg.p0, True
    elif t > L and not seg.fwd:
        t, foot, clamped = L, seg.p1, True
    else:
        foot = (seg.p0[0] + t * dx, seg.p0[1] + t * dy)
    n = (-dy, dx)
    e_n = (x - seg.p0[0]) * n[0] + (y - seg.p0[1]) * n[1]
    return Projection(i, t, s0 + t, foot, e_n, math.atan2(dy, dx), n, (0.0, 0.0), clamped)


def _arc_projection(arc: Arc, i: int, s0: float, x: float, y: float) -> Projection:
    cx, cy = arc.centre
    rx, ry = x - cx, y - cy
    rho = math.hypot(rx, ry)
    sg = arc.sense
    theta = (sg * (math.atan2(ry, rx) - arc.phi0)) % (2 * math.pi) if rho > 0 else 0.0
    clamped = rho == 0.0
    if theta > arc.sweep:
        # outside the arc's wedge: the nearer end (in angle)
        theta = arc.sweep if theta - arc.sweep < 2 * math.pi - theta else 0.0
        clamped = True
    phi = arc.phi0 + sg * theta
    h = wrap_angle(phi + sg * math.pi / 2)
    n = (-math.sin(h), math.cos(h))
    foot = (cx + arc.radius * math.cos(phi), cy + arc.radius * math.sin(phi))
    e_n = (x - foot[0]) * n[0] + (y - foot[1]) * n[1]
    # unclamped: h = phi + const, dphi/dp = (-sin phi, cos phi) / rho
    dh = (0.0, 0.0) if clamped else (-ry / (rho * rho), rx / (rho * rho))
    return Projection(i, theta, s0 + arc.radius * theta, foot, e_n, h, n, dh, clamped)


def _sine_projection(sn: Sine, i: int, x: float, y: float, guess: float | None) -> Projection:
    k = 2 * math.pi / sn.wavelength
    A = sn.amplitude
    sig = x if guess is None else guess
    for it in range(60):
        ph = k * (sig - sn.x_start)
        yc = sn.y0 + A * math.sin(ph)
        y1 = A * k * math.cos(ph)
        y2 = -A * k * k * math.sin(ph)
        g = -(x - sig) - (y - yc) * y1           # dD/dsigma, D = |p - c|^2 / 2
        H = 1.0 + y1 * y1 - (y - yc) * y2        # d2D/dsigma2
        if H < 0.1 * (1.0 + y1 * y1):
            H = 1.0 + y1 * y1                    # Gauss-Newton far from the curve
        step = g / H
        sig -= step
        if abs(step) <= 1e-15 * max(1.0, abs(sig)) and it >= 1:
            break
    ph = k * (sig - sn.x_start)
    yc = sn.y0 + A * math.sin(ph)
    y1 = A * k * math.cos(ph)
    y2 = -A * k * k * math.sin(ph)
    h = math.atan(y1)
    n = (-math.sin(h), math.cos(h))
    e_n = (x - sig) * n[0] + (y - yc) * n[1]
    kappa = y2 / (1.0 + y1 * y1) ** 1.5
    c = kappa / (1.0 - kappa * e_n)
    return Projection(i, sig, sig, (sig, yc), e_n, h, n, (c * math.cos(h), c * math.sin(h)), False)


def _piece_projection(path: RefPath, i: int, x: float, y: float, prev: Projection | None) -> Projection:
    pc = path.pieces[i]
    if isinstance(pc, Segment):
        return _segment_projection(pc, i, path.s_start[i], x, y)
    if isinstance(pc, Arc):
        return _arc_projection(pc, i, path.s_start[i], x, y)
    return _sine_projection(pc, i, x, y, None if prev is None or prev.piece != i else prev.u)


def project(path: RefPath, x: float, y: float, prev: Projection | None = None) -> Projection:
    """The nearest point of ``path`` to the horizontal position (``x``, ``y``) [m].

    Parameters
    ----------
    path : RefPath
    x, y : float
        Position [m].
    prev : Projection, optional
        The previous step's projection: then only its piece and the next two are searched
        (monotone progress: never back to an earlier piece).  None: every piece.

    Returns
    -------
    Projection
        The nearest candidate; within 1e-12 m of it an unclamped foot wins over a clamped one,
        then the later piece.  With one piece to search (a line, a sine; from a path's last
        piece on), that piece's nearest point.
    """
    n = len(path.pieces)
    lo = 0 if prev is None else prev.piece
    hi = n if prev is None else min(n, prev.piece + 3)
    if hi - lo == 1:  # one candidate: no search among candidates
        return _piece_projection(path, lo, float(x), float(y), prev)
    cands = [_piece_projection(path, i, float(x), float(y), prev) for i in range(lo, hi)]
    dist = [p.distance(x, y) for p in cands]
    dmin = min(dist)
    near = [p for p, d in zip(cands, dist) if d <= dmin + 1e-12]
    return ([p for p in near if not p.clamped] or near)[-1]


def project_many(path: RefPath, x: Sequence[float], y: Sequence[float]) -> list[Projection]:
    """:func:`project` along a run (each sample searching near the previous one's piece)."""
    out: list[Projection] = []
    prev = None
    for xi, yi in zip(np.asarray(x, float), np.asarray(y, float)):
        prev = project(path, float(xi), float(yi), prev)
        out.append(prev)
    return out


# ------------------------------------------------------------------ building paths
def parse_waypoints(text: Any, name: str = "waypoints") -> list[tuple[float, float]]:
    """Waypoints ``"x0 y0, x1 y1, ..."`` [m] (at least two, consecutive ones distinct, no
    reversal of direction).

    Raises
    ------
    ControllerError
        Naming ``name`` and the value: not a string, a pair that is not two finite numbers,
        fewer than two points, a repeated point or a 180° turn.
    """
    if not isinstance(text, str):
        raise ControllerError(f"{name} = {text!r} must be a string 'x0 y0, x1 y1, ...' [m]")
    pts = []
    for j, pair in enumerate(p for p in text.replace(";", ",").split(",") if p.strip()):
        parts = pair.split()
        try:
            xy = tuple(float(v) for v in parts)
        except ValueError:
            xy = ()
        if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
            raise ControllerError(f"{name} = {text!r}: point {j} {pair.strip()!r} is not two finite "
                                  "numbers 'x y' [m]")
        pts.append(xy)
    if len(pts) < 2:
        raise ControllerError(f"{name} = {text!r} must give at least two points 'x0 y0, x1 y1' [m]")
    for j in range(1, len(pts)):
        if math.hypot(pts[j][0] - pts[j - 1][0], pts[j][1] - pts[j - 1][1]) < 1e-9:
            raise ControllerError(f"{name} = {text!r}: points {j - 1} and {j} coincide")
    for j in range(1, len(pts) - 1):
        a = math.atan2(pts[j][1] - pts[j - 1][1], pts[j][0] - pts[j - 1][0])
        b = math.atan2(pts[j + 1][1] - pts[j][1], pts[j + 1][0] - pts[j][0])
        if abs(abs(wrap_angle(b - a)) - math.pi) < 1e-6:
            raise ControllerError(f"{name} = {text!r}: the path reverses at point {j} (a 180° turn)")
    return pts


def _polyline(pts: Sequence[tuple[float, float]]) -> tuple[list, list[float]]:
    pieces, s0, s = [], [], 0.0
    m = len(pts) - 1
    for j in range(m):
        seg = Segment(pts[j], pts[j + 1], back=(j == 0), fwd=(j == m - 1))
        pieces.append(seg)
        s0.append(s)
        s += seg.length
        if j < m - 1:
            a = math.atan2(*reversed(seg.direction))
            nxt = Segment(pts[j + 1], pts[j + 2])
            turn = wrap_angle(math.atan2(*reversed(nxt.direction)) - a)
            if abs(turn) > 1e-12:
                sg = math.copysign(1.0, turn)
                pieces.append(Arc(pts[j + 1], 0.0, sg, a - sg * math.pi / 2, abs(turn)))
                s0.append(s)
    return pieces, s0


def make_path(kind: int = 0, y_ref: float = 0.0, z_ref: float = 0.0, amplitude: float = 0.0,
              wavelength: float = 0.05, x_start: float = 0.0, radius: float = 0.02,
              sweep: float = math.pi / 2, waypoints: str = "", name: str = "controller") -> RefPath:
    """The path of a controller's parameters (see the module; lengths [m], angles [rad]).

    Raises
    ------
    ControllerError
        An unknown ``ref_kind``, a non-positive wavelength, a zero radius, a sweep outside
        (0, π), bad waypoints; the message names ``name``, the parameter and the value.
    """
    def bad(par, val, why):
        return ControllerError(f"{name}: {par} = {val!r} {why}")
    if kind not in PATH_KINDS:
        raise bad("ref_kind", kind, "must be 0 (line), 1 (sine), 2 (arc) or 3 (waypoints)")
    for par, val in (("y_ref", y_ref), ("z_ref", z_ref)):
        if not (isinstance(val, (int, float)) and math.isfinite(val)):
            raise bad(par, val, "must be a finite number [m]")
    if kind == 0:
        return RefPath((Segment((0.0, y_ref), (1.0, y_ref), back=True, fwd=True),), (0.0,), z_ref, 0)
    if kind == 1:
        if not (math.isfinite(wavelength) and wavelength > 0):
            raise bad("wavelength", wavelength, "must be a finite number > 0 [m]")
        return RefPath((Sine(y_ref, amplitude, wavelength, x_start),), (0.0,), z_ref, 1)
    if kind == 2:
        if not (math.isfinite(radius) and radius != 0):
            raise bad("radius", radius, "must be a finite non-zero number [m] (> 0 turns left)")
        if not (math.isfinite(sweep) and 0 < sweep < math.pi):
            raise bad("sweep", sweep, "must be in (0, π) [rad]")
        sg, R = math.copysign(1.0, radius), abs(radius)
        p0 = (x_start, y_ref)
        c = (x_start, y_ref + sg * R)
        phi0 = -sg * math.pi / 2
        arc = Arc(c, R, sg, phi0, sweep)
        phi1 = phi0 + sg * sweep
        p1 = (c[0] + R * math.cos(phi1), c[1] + R * math.sin(phi1))
        h1 = phi1 + sg * math.pi / 2
        pieces = (Segment((x_start - 1.0, y_ref), p0, back=True),
                  arc, Segment(p1, (p1[0] + math.cos(h1), p1[1] + math.sin(h1)), fwd=True))
        return RefPath(pieces, (-1.0, 0.0, R * sweep), z_ref, 2)
    pts = [(px, py + y_ref) for px, py in parse_waypoints(waypoints, f"{name}: waypoints")]
    pieces, s0 = _polyline(pts)
    return RefPath(tuple(pieces), tuple(s0), z_ref, 3)


#: keys of a reference-path dict (``metrics.json``'s ``reference``) -> make_path's keywords
_REF_KEYS = {"kind": "kind", "y0": "y_ref", "z_ref": "z_ref", "amplitude": "amplitude",
             "wavelength": "wavelength", "x_start": "x_start", "radius": "radius", "sweep": "sweep",
             "waypoints": "waypoints"}


def ref_from_params(values: Mapping[str, Any]) -> dict[str, Any]:
    """The path keywords of :func:`path_from_ref` from a controller unit's parameter values
    (``ref_kind``, ``y_ref``, ``z_ref``, the shape's ``amplitude`` … ``sweep`` where given,
    ``waypoints``): what the unit follows, for the metrics and the figures."""
    ref = {"kind": int(values.get("ref_kind", 0)), "y0": float(values.get("y_ref", 0.0)),
           "z_ref": float(values.get("z_ref", 0.0))}
    for k in ("amplitude", "wavelength", "x_start", "radius", "sweep"):
        if k in values:
            ref[k] = float(values[k])
    if values.get("waypoints"):
        ref["waypoints"] = str(values["waypoints"])
    return ref


def path_from_ref(ref: Mapping[str, Any] | RefPath | None) -> RefPath:
    """The path of a reference dict (keys ``kind``, ``y0``, ``z_ref``, ``amplitude``,
    ``wavelength``, ``x_start``, ``radius``, ``sweep``, ``waypoints``), or ``ref`` itself."""
    if isinstance(ref, RefPath):
        return ref
    kw = {_REF_KEYS[k]: v for k, v in dict(ref or {}).items() if k in _REF_KEYS}
    if "kind" in kw:
        kw["kind"] = int(kw["kind"])
    return make_path(name="reference", **kw)


def path_points(path: RefPath, x_range: tuple[float, float], n: int = 400) -> np.ndarray:
    """Points (x, y) [m] of the path for plotting, shape (m, 2): the sine over ``x_range``,
    the other kinds piece by piece with their extended ends reaching ``x_range``'s ends."""
    lo, hi = x_range
    if path.kind == 1:
        xs = np.linspace(lo, hi, n)
        sn = path.pieces[0]
        return np.column_stack([xs, sn.y0 + sn.amplitude * np.sin(2 * np.pi * (xs - sn.x_start) / sn.wavelength)])
    span = max(hi - lo, 1e-3)
    pts = []
    for pc in path.pieces:
        if isinstance(pc, Segment):
            d = pc.direction
            a = (pc.p0[0] - span * d[0], pc.p0[1] - span * d[1]) if pc.back else pc.p0
            b = (pc.p1[0] + span * d[0], pc.p1[1] + span * d[1]) if pc.fwd else pc.p1
            pts += [a, b]
        elif pc.radius > 0:
            ph = pc.phi0 + pc.sense * np.linspace(0, pc.sweep, 60)
            pts += list(zip(pc.centre[0] + pc.radius * np.cos(ph), pc.centre[1] + pc.radius * np.sin(ph)))
    return np.asarray(pts, float)
