"""The plant's compiled kernels: the right-hand side, its exact Jacobian and the fixed-step RK4
of the augmented system [x, S], in C99 (``csrc/helixplant_kernels.c``), bound with ctypes.

The C file is the only implementation of g(x, u, λ) and ∂g/∂z; it is compiled when the package
is installed (a setuptools extension without Python API, ``_libhelixplant``) and each
HelixPlant FMU carries the compiled library in its copy of this package, under a name without
the interpreter's tag (:data:`BUNDLED_LIBRARY`), so any Python loads it; loading it costs
milliseconds and nothing is compiled or cached at run time.  :class:`helixplant.model.PlantModel`
packs its parameters into :class:`ModelArrays` and calls the functions below.

The layout of z is (x [6], p_m [3], M [3], Ω [3], θ [6]) with
θ = (eta1, eta2, eta_gel, E_gel, m_head).  Every derivative is hand-derived (see the
comments in the C file) and checked against central differences in the tests.
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import sys
import threading
from pathlib import Path

import numpy as np

__all__ = ["NZ", "ITH", "N_AUX", "N_PR", "ModelArrays", "SensIndex", "library_path", "library_names",
           "BUNDLED_LIBRARY", "rhs", "advance", "StepOpts", "StepInfo", "step", "body_distance", "reynolds",
           "stalled", "resistance_body", "rotation", "dipole_field", "dipole_force", "rodrigues",
           "left_jacobian", "skew", "cross"]

NZ = 20
ITH = 15
K_MU = 1e-7  # mu0 / (4 pi) [T m / A]
ABI_VERSION = 4
#: most magnet-derivative columns :func:`advance` takes (HP_MAX_NQ)
MAX_NQ = 8

# integer flags (FL_SATCACHE: bit k set = Minv_sat[k] holds the inverse wholly in medium k + 1)
FL_POSMODE, FL_FORCE, FL_PRINTED, FL_GEL, FL_SATCACHE = 0, 1, 2, 3, 4
N_FLAGS = 5
# scalar parameters
PR_WIDTH, PR_C, PR_MASS, PR_VOL, PR_RHO1, PR_RHO2, PR_SAT, PR_MIND2, PR_OMFLOOR = range(9)
N_PR = 9
# aux layout
AUX_U, AUX_W, AUX_B, AUX_FM, AUX_TM, AUX_AXIS = 0, 3, 6, 9, 12, 15
AUX_TAIL, AUX_HEADSIG, AUX_DBDD, AUX_DBDM, AUX_HEADV, AUX_ETAR = 18, 19, 20, 29, 38, 41
N_AUX = 42
# status codes
OK, ERR_EULER, ERR_MAGNET, ERR_NONFINITE, ERR_SINGULAR, ERR_NOMEM, ERR_ARGS, ERR_GEL, ERR_TOLERANCE = range(9)

LIBRARY_STEM = "_libhelixplant"
#: the kernels' library in an FMU's copy of this package (see :func:`library_path`): without an
#: interpreter tag, since it has no Python API and loads in any Python the FMU runs in
BUNDLED_LIBRARY = {"win32": "libhelixplant.dll", "darwin": "libhelixplant.dylib"}.get(
    sys.platform, "libhelixplant.so")


def library_names() -> list[str]:
    """The file names :func:`library_path` tries, in order: the installed package's extension
    module (``_libhelixplant`` with this interpreter's suffixes, e.g.
    ``.cpython-311-x86_64-linux-gnu.so``), then :data:`BUNDLED_LIBRARY`, the untagged name the FMUs
    bundle (``helixcosim build`` copies the installed library under it)."""
    return [f"{LIBRARY_STEM}{s}" for s in importlib.machinery.EXTENSION_SUFFIXES] + [BUNDLED_LIBRARY]


def library_path(folder: Path | None = None) -> Path:
    """The compiled kernels' shared library in ``folder`` (default: this package's folder)."""
    here = Path(folder) if folder is not None else Path(__file__).resolve().parent
    names = library_names()
    for name in names:
        path = here / name
        if path.is_file():
            return path
    raise ImportError(
        f"the plant's compiled kernels are missing from {here} (looked for {', '.join(names)}): "
        "install the package (pip install .), which compiles csrc/helixplant_kernels.c, or rebuild "
        "the FMU with helixcosim build")


_dp = ctypes.POINTER(ctypes.c_double)
_ip = ctypes.POINTER(ctypes.c_int64)


class _Model(ctypes.Structure):
    _fields_ = [(n, _dp) for n in ("theta",)] + [("flags", _ip)] + [
        (n, _dp) for n in ("pr", "points", "Gflat", "Wtail", "Whead", "head", "cov", "e_m",
                           "axis", "n_if", "gvec", "Minv_sat")] + [("n_pts", ctypes.c_int64)]


class _Sens(ctypes.Structure):
    _fields_ = [("act_q", _ip), ("act_col", _ip), ("pl_zcol", _ip), ("pl_col", _ip),
                ("n_act", ctypes.c_int64), ("n_pl", ctypes.c_int64)]


class StepOpts(ctypes.Structure):
    """hp_step_opts (csrc/helixplant_kernels.h): rtol [1], atol_pos [m], atol_ang [rad],
    max_step [s], max_substeps, magnet_radius, magnet_height, head_radius, tail_radius [m]."""
    _fields_ = [("rtol", ctypes.c_double), ("atol_pos", ctypes.c_double),
                ("atol_ang", ctypes.c_double), ("max_step", ctypes.c_double),
                ("max_substeps", ctypes.c_int64)] + [
        (n, ctypes.c_double) for n in ("magnet_radius", "magnet_height", "head_radius", "tail_radius")]


class StepInfo(ctypes.Structure):
    """hp_step_info: substeps, rejected, n_rhs, err (largest scaled error), advanced [s],
    distance (head centre to magnet centre) [m], contact (0 none, 1 head, 2 tail)."""
    _fields_ = [("substeps", ctypes.c_int64), ("rejected", ctypes.c_int64), ("n_rhs", ctypes.c_int64),
                ("err", ctypes.c_double), ("advanced", ctypes.c_double), ("distance", ctypes.c_double),
                ("contact", ctypes.c_int)]

    def as_dict(self) -> dict:
        return {n: getattr(self, n) for n, _ in self._fields_}


def _load() -> ctypes.CDLL:
    lib = ctypes.CDLL(str(library_path()))
    vp, i64, ci, cd = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int, ctypes.c_double
    lib.hp_abi_version.restype = ci
    lib.hp_abi_version.argtypes = []
    if lib.hp_abi_version() != ABI_VERSION:
        raise ImportError(f"{library_path()} has kernel ABI version {lib.hp_abi_version()}, "
                          f"this package needs {ABI_VERSION}: reinstall the package")
    lib.hp_rhs.restype = ci
    lib.hp_rhs.argtypes = [vp, vp, vp, vp, vp, ci, ci, vp, vp, vp]
    lib.hp_advance.restype = ci
    lib.hp_advance.argtypes = [vp, vp, vp, i64, i64, cd] + [vp] * 4 + [i64] + [vp] * 4 + [vp, vp]
    lib.hp_step.restype = ci
    lib.hp_step.argtypes = [vp, vp, vp, i64, cd] + [vp] * 4 + [i64] + [vp] * 4 + [vp, vp, vp]
    lib.hp_body_distance.restype = cd
    lib.hp_body_distance.argtypes = [vp, vp, vp, cd, cd]
    lib.hp_reynolds.restype = cd
    lib.hp_reynolds.argtypes = [vp, vp, cd, cd]
    lib.hp_stalled.restype = ci
    lib.hp_stalled.argtypes = [vp, vp, vp]
    lib.hp_resistance_body.restype = ci
    lib.hp_resistance_body.argtypes = [vp, vp, cd, vp]
    lib.hp_rotation.restype = None
    lib.hp_rotation.argtypes = [cd, cd, cd, ci, vp, vp]
    lib.hp_dipole_field.restype = None
    lib.hp_dipole_field.argtypes = [vp, vp, ci, vp, vp, vp]
    lib.hp_dipole_force.restype = None
    lib.hp_dipole_force.argtypes = [vp, vp, vp, ci, vp, vp, vp, vp]
    for name in ("hp_rodrigues", "hp_left_jacobian"):
        getattr(lib, name).restype = None
        getattr(lib, name).argtypes = [vp, vp]
    return lib


_LIB = _load()


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


def _vec(a, n: int, name: str) -> np.ndarray:
    """``a`` as a C-contiguous float64 array of ``n`` elements (a copy only when needed)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.size != n:
        raise ValueError(f"{name} must have {n} elements, not shape {a.shape}")
    return a


def _out(a: np.ndarray, n: int, name: str) -> np.ndarray:
    """An output buffer the kernel writes into: it must be float64, C-contiguous, of ``n``
    elements (never copied, or the result would be lost)."""
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
            and a.flags.writeable and a.size == n):
        raise ValueError(f"{name} must be a writeable C-contiguous float64 array of {n} elements")
    return a


class ModelArrays(tuple):
    """The model's arrays (theta, flags, pr, points, Gflat, Wtail, Whead, head, cov, e_m, axis,
    n_if, gvec, Minv_sat), each C-contiguous, and the C struct that points into them.
    The arrays are borrowed by the struct: they must not be replaced (changing their values in
    place, as :class:`~helixplant.model.PlantModel` does for ``Minv_sat``, is seen)."""

    def __new__(cls, arrays):
        c = np.ascontiguousarray
        (theta, flags, pr, points, Gflat, Wtail, Whead, head, cov, e_m, axis, n_if, gvec,
         Minv_sat) = arrays
        f64 = lambda a: c(a, dtype=np.float64)  # noqa: E731
        items = (f64(theta), c(flags, dtype=np.int64), f64(pr), f64(points), f64(Gflat),
                 f64(Wtail), f64(Whead), f64(head), f64(cov), f64(e_m), f64(axis),
                 f64(n_if), f64(gvec), f64(Minv_sat))
        n_pts = items[3].shape[0]
        sizes = (NZ - ITH, N_FLAGS, N_PR, 3 * n_pts, 36 * n_pts, 36, 36, 3, 3, 3, 3, 3, 3, 72)
        names = ("theta", "flags", "pr", "points", "Gflat", "Wtail", "Whead", "head", "cov", "e_m",
                 "axis", "n_if", "gvec", "Minv_sat")
        for a, n, name in zip(items, sizes, names):
            if a.size != n:
                raise ValueError(f"model array {name} has {a.size} elements, not {n}")
        if n_pts < 1:
            raise ValueError("the model needs at least one tail segment")
        self = super().__new__(cls, items)
        st = _Model()
        for a, name in zip(items, names):
            setattr(st, name, a.ctypes.data_as(_ip if name == "flags" else _dp))
        st.n_pts = n_pts
        self.struct = st
        self.ref = ctypes.addressof(st)
        return self


def _model(ma) -> ModelArrays:
    return ma if isinstance(ma, ModelArrays) else ModelArrays(ma)


class _Scratch(threading.local):
    """Per-thread buffers with their addresses computed once: the binding copies its inputs in
    and its outputs out (half a microsecond each) instead of asking numpy for the address of
    every argument (1.5 µs each); per thread, because ctypes releases the GIL during a call."""

    def __init__(self):
        self.u = np.zeros(15)     # x (6), p_m (3), M (3), Omega (3)
        self.g = np.zeros(6)
        self.J = np.zeros((6, NZ))
        self.aux = np.zeros(N_AUX)
        # pos, vel, M0, Om (3 each), dpos, dvel, dM0, dOm (3 x nq each, nq <= MAX_NQ)
        self.mag = np.zeros(12 + 12 * MAX_NQ)
        self.S = np.zeros(48)     # S (6 x k, row-major; grown when k > 8)
        base = self.u.ctypes.data
        self.px, self.ppm, self.pM, self.pOm = base, base + 48, base + 72, base + 96
        self.pg, self.pJ, self.paux = self.g.ctypes.data, self.J.ctypes.data, self.aux.ctypes.data
        m = self.mag.ctypes.data
        self.pmag = [m + 8 * o for o in (0, 3, 6, 9)]
        #: nq -> the addresses of dpos, dvel, dM0, dOm in mag
        self.pdmag = {q: [m + 8 * (12 + 3 * q * j) for j in range(4)] for q in range(MAX_NQ + 1)}
        self.pS = self.S.ctypes.data
        self.done = ctypes.c_int64(0)
        self.pdone = ctypes.addressof(self.done)
        # the small kernels' arguments: three 6-vectors in, a 3x3 and a 3x3x3 out
        self.a, self.b, self.c = np.zeros(6), np.zeros(6), np.zeros(6)
        self.R, self.dR = np.zeros((3, 3)), np.zeros((3, 3, 3))
        self.pa, self.pb, self.pc = self.a.ctypes.data, self.b.ctypes.data, self.c.ctypes.data
        self.pR, self.pdR = self.R.ctypes.data, self.dR.ctypes.data


_SCR = _Scratch()


def _size_error(items) -> ValueError | None:
    """The error naming the first of ``items`` (name, value, size) whose size is wrong."""
    for name, v, n in items:
        if np.size(v) != n:
            return ValueError(f"{name} must have {n} elements, not shape {np.shape(v)}")
    return None


def rhs(x, pm, M, Om, ma, want_jac, want_aux, g, J, aux) -> int:
    """ẋ = g(x, u, λ) into ``g`` (6,); ∂g/∂z into ``J`` (6, NZ) if want_jac; diagnostics into
    ``aux`` (N_AUX,) if want_aux.  Returns a status code (OK, ERR_EULER, ERR_MAGNET, ...)."""
    ma = _model(ma)
    s = _SCR
    u = s.u
    try:
        u[0:6] = x
        u[6:9] = pm
        u[9:12] = M
        u[12:15] = Om
    except ValueError:
        raise _size_error((("x", x, 6), ("pm", pm, 3), ("M", M, 3), ("Om", Om, 3))) or \
            ValueError("rhs: x, pm, M, Om must be numeric") from None
    st = _LIB.hp_rhs(ma.ref, s.px, s.ppm, s.pM, s.pOm, bool(want_jac), bool(want_aux), s.pg, s.pJ,
                     s.paux)
    g[:] = s.g
    if want_jac:
        J[...] = s.J
    if want_aux:
        aux[:] = s.aux
    return st


def _ints(v) -> np.ndarray:
    return np.ascontiguousarray(v, dtype=np.int64)


class SensIndex(tuple):
    """The sensitivity columns (act_q, act_col, pl_zcol, pl_col) as int64 arrays, and the C
    struct that points into them (build it once, e.g. per integrator, and pass it to
    :func:`advance`)."""

    def __new__(cls, sens):
        arrays = tuple(_ints(a) for a in sens)
        if len(arrays) != 4:
            raise ValueError("sens must be (act_q, act_col, pl_zcol, pl_col)")
        act_q, act_col, pl_zcol, pl_col = arrays
        if act_q.size != act_col.size or pl_zcol.size != pl_col.size:
            raise ValueError("sens: the actuator and plant index arrays must pair up")
        self = super().__new__(cls, arrays)
        self.struct = _Sens(act_q.ctypes.data_as(_ip), act_col.ctypes.data_as(_ip),
                            pl_zcol.ctypes.data_as(_ip), pl_col.ctypes.data_as(_ip), act_q.size,
                            pl_zcol.size)
        self.ref = ctypes.addressof(self.struct)
        return self


def _stage(call, x, S, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens):
    """Checks the arguments :func:`advance` and :func:`step` share and copies x, S and the magnet
    state into the scratch buffers the C call reads (``call`` names the function in messages).
    Returns (k, nq, sens as a SensIndex kept alive for the call, the (6, k) view of S's scratch)."""
    _out(x, 6, "x")
    if not (isinstance(S, np.ndarray) and S.ndim == 2 and S.shape[0] == 6):
        raise ValueError("S must be an array of shape (6, k)")
    k = S.shape[1]
    _out(S, 6 * k, "S")
    sens = sens if isinstance(sens, SensIndex) else SensIndex(sens)  # (kept alive for the call)
    nq = np.size(dpos) // 3
    if not 0 <= nq <= MAX_NQ:
        raise ValueError(f"{call}: {nq} magnet-derivative columns, at most {MAX_NQ}")
    s = _SCR
    mag, w = s.mag, 3 * nq
    try:
        mag[0:3] = pos
        mag[3:6] = vel
        mag[6:9] = M0
        mag[9:12] = Om
        if w or np.size(dvel) or np.size(dM0) or np.size(dOm):  # (none: nothing to copy)
            mag[12:12 + w] = np.ravel(dpos)
            mag[12 + w:12 + 2 * w] = np.ravel(dvel)
            mag[12 + 2 * w:12 + 3 * w] = np.ravel(dM0)
            mag[12 + 3 * w:12 + 4 * w] = np.ravel(dOm)
    except ValueError:
        raise _size_error((("pos", pos, 3), ("vel", vel, 3), ("M0", M0, 3), ("Om", Om, 3),
                           ("dpos", dpos, w), ("dvel", dvel, w), ("dM0", dM0, w), ("dOm", dOm, w))) or \
            ValueError(f"{call}: the magnet state must be numeric") from None
    if s.S.size < 6 * k:  # more columns than the scratch holds (a parameter listed twice)
        s.S = np.zeros(6 * k)
        s.pS = s.S.ctypes.data
    s.u[0:6] = x
    Sc = s.S[: 6 * k].reshape(6, k)  # contiguous, at the buffer's start
    Sc[...] = S
    return k, nq, sens, Sc


def advance(x, S, n, dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens, ma) -> tuple[int, int]:
    """``n`` RK4 steps of ``dt`` of [x, S] in place, the magnet moving uniformly from the step
    start.  ``dpos``, ``dvel``, ``dM0``, ``dOm``: (3, nq), nq <= :data:`MAX_NQ` magnet-derivative
    columns (``act_q`` indexes them).  ``sens`` = (act_q, act_col, pl_zcol, pl_col).
    Returns (status, substeps done)."""
    ma = _model(ma)
    k, nq, sens, Sc = _stage("advance", x, S, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens)
    s = _SCR
    status = _LIB.hp_advance(ma.ref, s.px, s.pS, k, int(n), float(dt), *s.pmag, nq, *s.pdmag[nq],
                             sens.ref, s.pdone)
    x[:] = s.u[0:6]
    S[...] = Sc
    if status == ERR_ARGS:
        raise ValueError(f"advance: bad arguments (n = {n!r}, sensitivity indices {sens!r})")
    return status, s.done.value


def step(x, S, h, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens, ma, opts: StepOpts
         ) -> tuple[int, StepInfo]:
    """One error-controlled communication step of ``h`` seconds of [x, S] in place
    (``hp_step``: RK4 substeps with an embedded error estimate, the contact test against the
    magnet's body); arguments as :func:`advance`, ``opts`` a :class:`StepOpts`.  Returns
    (status, info); on a status other than OK, x and S are unchanged."""
    ma = _model(ma)
    k, nq, sens, Sc = _stage("step", x, S, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens)
    s = _SCR
    info = StepInfo()
    status = _LIB.hp_step(ma.ref, s.px, s.pS, k, float(h), *s.pmag, nq, *s.pdmag[nq], sens.ref,
                          ctypes.addressof(opts), ctypes.addressof(info))
    if status == ERR_ARGS:
        raise ValueError(f"step: bad arguments (h = {h!r}, options {dict((n, getattr(opts, n)) for n, _ in opts._fields_)}, "
                         f"sensitivity indices {sens!r})")
    x[:] = s.u[0:6]
    S[...] = Sc
    return status, info


def body_distance(p, c, axis, radius: float, height: float) -> float:
    """Signed distance [m] of point ``p`` from the disk (``radius``, ``height`` [m]) centred at
    ``c`` with its axis along ``axis`` (None or zero: the bounding sphere); negative inside."""
    ax = None if axis is None else _vec(axis, 3, "axis")
    p, c = _vec(p, 3, "p"), _vec(c, 3, "c")  # kept alive for the call
    return _LIB.hp_body_distance(_ptr(p), _ptr(c), None if ax is None else _ptr(ax), float(radius),
                                 float(height))


def _scratch_in(buf: np.ndarray, v, n: int, name: str) -> None:
    """Copy ``v`` (``n`` numbers) into the start of the scratch buffer ``buf``, or raise the
    error :func:`_vec` raises (the small kernels read their inputs from the thread's scratch:
    a copy costs less than asking numpy for the address of a new array)."""
    try:
        buf[:n] = v
    except (ValueError, TypeError):  # another shape of n numbers, or the error naming the argument
        buf[:n] = _vec(v, n, name).ravel()


def reynolds(U, head_sigma: float, length: float, ma) -> float:
    """The robot's Reynolds number |U| length rho / eta (``hp_reynolds``), rho and eta of the
    medium the head is in (mixed linearly by its medium-2 weight ``head_sigma``)."""
    ma = _model(ma)
    s = _SCR
    _scratch_in(s.a, U, 3, "U")
    return _LIB.hp_reynolds(ma.ref, s.pa, float(head_sigma), float(length))


def stalled(x_before, x_after, M) -> bool:
    """True when the six states are bit-identical over a step while the moment ``M`` is non-zero."""
    s = _SCR
    _scratch_in(s.a, x_before, 6, "x_before")
    _scratch_in(s.b, x_after, 6, "x_after")
    _scratch_in(s.c, M, 3, "M")
    return bool(_LIB.hp_stalled(s.pa, s.pb, s.pc))


def resistance_body(x, spin, ma) -> np.ndarray:
    """The body-frame 6x6 resistance matrix about the reference point (the CoM) at state ``x``,
    the robot spinning about its axis at ``spin`` [rad/s] (only the gel depends on it)."""
    ma = _model(ma)
    out = np.empty((6, 6))
    x = _vec(x, 6, "x")  # held until the call returns: _ptr of a temporary would dangle
    st = _LIB.hp_resistance_body(ma.ref, _ptr(x), float(spin), _ptr(out))
    if st != OK:
        raise MemoryError("hp_resistance_body: out of memory")
    return out


def rotation(a, b, c, want_d):
    """R = Rz(c) Ry(b) Rx(a) and dR/d(a, b, c) (zeros unless ``want_d``), shapes (3, 3), (3, 3, 3)."""
    s = _SCR
    _LIB.hp_rotation(float(a), float(b), float(c), bool(want_d), s.pR, s.pdR)
    return s.R.copy(), s.dR.copy()


def dipole_field(d, M, want_jac):
    """B, ∂B/∂d, ∂B/∂M (zeros unless ``want_jac``) of a dipole ``M`` at offset ``d``."""
    B, dB_dd, dB_dM = np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    d, M = _vec(d, 3, "d"), _vec(M, 3, "M")  # held until the call returns
    _LIB.hp_dipole_field(_ptr(d), _ptr(M), bool(want_jac), _ptr(B),
                         _ptr(dB_dd), _ptr(dB_dM))
    return B, dB_dd, dB_dM


def dipole_force(d, M, m, want_jac):
    """F = ∇(m·B) and ∂F/∂d, ∂F/∂M, ∂F/∂m (zeros unless ``want_jac``)."""
    F, dd, dM, dm = np.empty(3), np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    d, M, m = _vec(d, 3, "d"), _vec(M, 3, "M"), _vec(m, 3, "m")  # held until the call returns
    _LIB.hp_dipole_force(_ptr(d), _ptr(M), _ptr(m),
                         bool(want_jac), _ptr(F), _ptr(dd), _ptr(dM), _ptr(dm))
    return F, dd, dM, dm


def rodrigues(phi) -> np.ndarray:
    """exp([φ]x), the rotation by |φ| about φ/|φ|."""
    s = _SCR
    _scratch_in(s.a, phi, 3, "phi")
    _LIB.hp_rodrigues(s.pa, s.pR)
    return s.R.copy()


def left_jacobian(phi) -> np.ndarray:
    """The left Jacobian J_l(φ) of SO(3)."""
    out = np.empty((3, 3))
    phi = _vec(phi, 3, "phi")  # held until the call returns
    _LIB.hp_left_jacobian(_ptr(phi), _ptr(out))
    return out


def skew(v) -> np.ndarray:
    """Cross-product matrix [v]x with [v]x w = v x w; v of shape (..., 3) (the package's one
    implementation: :mod:`helixplant.drag` and :mod:`helixplant.simulate` use it)."""
    v = np.asarray(v, dtype=float)
    if v.ndim == 1:
        a, b, c = v.tolist()
        return np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])
    z = np.zeros(v.shape[:-1])
    return np.stack([
        np.stack([z, -v[..., 2], v[..., 1]], -1),
        np.stack([v[..., 2], z, -v[..., 0]], -1),
        np.stack([-v[..., 1], v[..., 0], z], -1),
    ], -2)


def cross(a, b) -> np.ndarray:
    """a x b for 3-vectors."""
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype == np.float64:
        a, b = a.tolist(), b.tolist()  # Python floats: the same double arithmetic, without numpy scalars
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]], dtype=float)
