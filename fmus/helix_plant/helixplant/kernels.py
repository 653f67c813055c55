"""Compiled kernels (numba) of the plant's right-hand side, its exact Jacobian, and the
fixed-step RK4 of the augmented system [x, S].

These are the only implementation of g(x, u, λ) and ∂g/∂z; :class:`helixplant.model.PlantModel`
packs its parameters into arrays and calls them.  The layout of z is (x [6], p_m [3], M [3],
Ω [3], θ [6]) with θ = (eta1, eta2, eta_gel, E_gel, k_gel, m_head).  Every derivative is
hand-derived (see the comments) and checked against central differences in the tests.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

NZ = 21
ITH = 15
K_MU = 1e-7  # mu0 / (4 pi) [T m / A]

# integer flags
FL_POSMODE, FL_FORCE, FL_PRINTED, FL_GEL, FL_KV, FL_SATCACHE = 0, 1, 2, 3, 4, 5
# scalar parameters
PR_WIDTH, PR_C, PR_MASS, PR_VOL, PR_RHO1, PR_RHO2, PR_SAT, PR_MIND2, PR_OMFLOOR = range(9)
N_PR = 9
# aux layout
AUX_U, AUX_W, AUX_B, AUX_FM, AUX_TM, AUX_AXIS = 0, 3, 6, 9, 12, 15
AUX_TAIL, AUX_HEADSIG, AUX_DBDD, AUX_DBDM, AUX_HEADV = 18, 19, 20, 29, 38
N_AUX = 41
# status codes
OK, ERR_EULER, ERR_MAGNET = 0, 1, 2


@njit(cache=True)
def mm(A, B):
    """A @ B for small matrices (explicit loops: BLAS call overhead dominates at this size)."""
    n, k = A.shape
    m = B.shape[1]
    C = np.zeros((n, m))
    for i in range(n):
        for j in range(k):
            a = A[i, j]
            if a != 0.0:
                for c in range(m):
                    C[i, c] += a * B[j, c]
    return C


@njit(cache=True)
def mv(A, x):
    """A @ x for a small matrix and a vector."""
    n, k = A.shape
    y = np.zeros(n)
    for i in range(n):
        s = 0.0
        for j in range(k):
            s += A[i, j] * x[j]
        y[i] = s
    return y


@njit(cache=True)
def vm(x, A):
    """x @ A for a vector and a matrix."""
    n, k = A.shape
    y = np.zeros(k)
    for i in range(n):
        xi = x[i]
        if xi != 0.0:
            for j in range(k):
                y[j] += xi * A[i, j]
    return y


@njit(cache=True)
def skew(v):
    S = np.zeros((3, 3))
    S[0, 1] = -v[2]
    S[0, 2] = v[1]
    S[1, 0] = v[2]
    S[1, 2] = -v[0]
    S[2, 0] = -v[1]
    S[2, 1] = v[0]
    return S


@njit(cache=True)
def cross(a, b):
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit(cache=True)
def rotation(a, b, c, want_d):
    """R = Rz(c) Ry(b) Rx(a); dR/da = R [e_x]x, dR/db = R [Rx(a)ᵀ e_y]x, dR/dc = [e_z]x R."""
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    R = np.empty((3, 3))
    R[0, 0] = cc * cb
    R[0, 1] = cc * sb * sa - sc * ca
    R[0, 2] = cc * sb * ca + sc * sa
    R[1, 0] = sc * cb
    R[1, 1] = sc * sb * sa + cc * ca
    R[1, 2] = sc * sb * ca - cc * sa
    R[2, 0] = -sb
    R[2, 1] = cb * sa
    R[2, 2] = cb * ca
    dR = np.zeros((3, 3, 3))
    if want_d:
        Kx = np.zeros((3, 3))
        Kx[1, 2] = -1.0
        Kx[2, 1] = 1.0
        Ky = np.zeros((3, 3))
        Ky[0, 1] = sa
        Ky[0, 2] = ca
        Ky[1, 0] = -sa
        Ky[2, 0] = -ca
        Kz = np.zeros((3, 3))
        Kz[0, 1] = -1.0
        Kz[1, 0] = 1.0
        dR[0] = mm(R, Kx)
        dR[1] = mm(R, Ky)
        dR[2] = mm(Kz, R)
    return R, dR


@njit(cache=True)
def dipole_field(d, M, want_jac):
    """B = μ0/(4π)[3(M·d)d/r⁵ − M/r³]; ∂B/∂d = μ0/(4π)[3(d Mᵀ + M dᵀ + (M·d)I)/r⁵ − 15(M·d)d dᵀ/r⁷];
    ∂B/∂M = μ0/(4π)[3 d dᵀ/r⁵ − I/r³]."""
    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    r = math.sqrt(r2)
    r3 = r2 * r
    r5 = r3 * r2
    r7 = r5 * r2
    Md = M[0] * d[0] + M[1] * d[1] + M[2] * d[2]
    B = K_MU * (3.0 * Md * d / r5 - M / r3)
    dB_dd = np.zeros((3, 3))
    dB_dM = np.zeros((3, 3))
    if want_jac:
        for i in range(3):
            for j in range(3):
                dij = 1.0 if i == j else 0.0
                dB_dd[i, j] = K_MU * (3.0 * (d[i] * M[j] + M[i] * d[j] + Md * dij) / r5
                                      - 15.0 * Md * d[i] * d[j] / r7)
                dB_dM[i, j] = K_MU * (3.0 * d[i] * d[j] / r5 - dij / r3)
    return B, dB_dd, dB_dM


@njit(cache=True)
def dipole_force(d, M, m, want_jac):
    """F = ∇(m·B) = k[((M·d)m + (m·d)M + (M·m)d)/r⁵ − 5(M·d)(m·d)d/r⁷], k = 3μ0/(4π), and
    ∂F/∂d = k[(m Mᵀ + M mᵀ + (M·m)I)/r⁵ − 5 lin dᵀ/r⁷ − 5(d((m·d)M + (M·d)m)ᵀ + (M·d)(m·d)I)/r⁷
              + 35(M·d)(m·d)d dᵀ/r⁹],  ∂F/∂M = k[(m dᵀ + (m·d)I + d mᵀ)/r⁵ − 5(m·d)d dᵀ/r⁷]
    (and M <-> m for ∂F/∂m)."""
    r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    r = math.sqrt(r2)
    r5 = r2 * r2 * r
    r7 = r5 * r2
    r9 = r7 * r2
    Md = M[0] * d[0] + M[1] * d[1] + M[2] * d[2]
    md = m[0] * d[0] + m[1] * d[1] + m[2] * d[2]
    Mm = M[0] * m[0] + M[1] * m[1] + M[2] * m[2]
    k = 3.0 * K_MU
    lin = Md * m + md * M + Mm * d
    F = k * (lin / r5 - 5.0 * Md * md * d / r7)
    dF_dd = np.zeros((3, 3))
    dF_dM = np.zeros((3, 3))
    dF_dm = np.zeros((3, 3))
    if want_jac:
        for i in range(3):
            for j in range(3):
                dij = 1.0 if i == j else 0.0
                dF_dd[i, j] = k * ((m[i] * M[j] + M[i] * m[j] + Mm * dij) / r5
                                   - 5.0 * lin[i] * d[j] / r7
                                   - 5.0 * (d[i] * (md * M[j] + Md * m[j]) + Md * md * dij) / r7
                                   + 35.0 * Md * md * d[i] * d[j] / r9)
                dF_dM[i, j] = k * ((m[i] * d[j] + md * dij + d[i] * m[j]) / r5 - 5.0 * md * d[i] * d[j] / r7)
                dF_dm[i, j] = k * ((M[i] * d[j] + Md * dij + d[i] * M[j]) / r5 - 5.0 * Md * d[i] * d[j] / r7)
    return F, dF_dd, dF_dM, dF_dm


@njit(cache=True)
def smooth_step(d, width):
    """σ = (1 + tanh(d/w))/2 and dσ/dd (a sharp step with zero derivative when w = 0)."""
    if width <= 0.0:
        return (1.0 if d > 0.0 else 0.0), 0.0
    th = math.tanh(d / width)
    return 0.5 * (1.0 + th), 0.5 * (1.0 - th * th) / width


@njit(cache=True)
def medium_coefficients(theta, Om, flags, om_floor, want_jac):
    """(a1, b1, a2, b2) [Pa s]: translational and other scales of the two media, and d/dz."""
    ab = np.empty(4)
    D = np.zeros((4, NZ))
    eta1 = theta[0]
    ab[0] = eta1
    ab[1] = eta1
    if want_jac:
        D[0, ITH] = 1.0
        D[1, ITH] = 1.0
    if flags[FL_GEL] == 0:
        ab[2] = theta[1]
        ab[3] = theta[1]
        if want_jac:
            D[2, ITH + 1] = 1.0
            D[3, ITH + 1] = 1.0
        return ab, D
    eta_gel, E, kg = theta[2], theta[3], theta[4]
    he = eta_gel
    el = 0.0
    wn = 0.0
    w = 1.0
    if flags[FL_KV] != 0:
        wn = math.sqrt(Om[0] * Om[0] + Om[1] * Om[1] + Om[2] * Om[2])
        w = max(wn, om_floor)
        el = E / (3.0 * w)
        he = math.sqrt(eta_gel * eta_gel + el * el)
    ab[3] = he
    ab[2] = kg * he
    if want_jac:
        D[3, ITH + 2] = eta_gel / he
        if flags[FL_KV] != 0:
            D[3, ITH + 3] = el / (3.0 * w) / he
            if wn > om_floor:
                for i in range(3):
                    D[3, 12 + i] = -el * el / he * Om[i] / (wn * wn)
        for c in range(NZ):
            D[2, c] = kg * D[3, c]
        D[2, ITH + 4] += he
    return ab, D


@njit(cache=True)
def media(r, R, hl, points, n_if, pr):
    """Medium-2 weights σ_i of the segments and σ_h of the head, their derivatives with respect
    to the signed distance, and whether all are saturated (robot wholly on one side)."""
    width, c_if = pr[PR_WIDTH], pr[PR_C]
    n_pts = points.shape[0]
    dc = r[0] * n_if[0] + r[1] * n_if[1] + r[2] * n_if[2] - c_if
    saturated = abs(dc) > pr[PR_SAT]
    sig = np.empty(n_pts)
    dsig = np.zeros(n_pts)
    if saturated:
        side = 1.0 if dc > 0.0 else 0.0
        sig[:] = side
        return sig, dsig, side, 0.0, True
    nR = vm(n_if, R)  # n·(R s) = (Rᵀ n)·s
    for i in range(n_pts):
        di = dc + nR[0] * points[i, 0] + nR[1] * points[i, 1] + nR[2] * points[i, 2]
        sig[i], dsig[i] = smooth_step(di, width)
    sh, dsh = smooth_step(dc + n_if[0] * hl[0] + n_if[1] * hl[1] + n_if[2] * hl[2], width)
    return sig, dsig, sh, dsh, False


@njit(cache=True)
def assemble(sig, sh, Gflat, Ttail, Qtail, Ahead, Bhead, saturated):
    """(Xa1, Xa2, Xb1, Xb2) with M_body = a1 Xa1 + a2 Xa2 + b1 Xb1 + b2 Xb2 (Eq. 8): the tail
    segments weighted by their medium, the translational (U-U) block scaled by a, the rest by b.
    When every weight is saturated (all equal to sh) the sum is sh times the whole tail."""
    if saturated:
        W = sh * (Ttail + Qtail)
    else:
        W = vm(sig, Gflat).reshape(6, 6)
    PW = np.zeros((6, 6))
    PW[:3, :3] = W[:3, :3]
    Xa1 = Ttail - PW + (1.0 - sh) * Ahead
    Xa2 = PW + sh * Ahead
    Xb1 = Qtail - (W - PW) + (1.0 - sh) * Bhead
    Xb2 = (W - PW) + sh * Bhead
    return Xa1, Xa2, Xb1, Xb2


@njit(cache=True)
def resistance_body(x, Om, ma):
    """The body-frame 6x6 resistance matrix about the CoM at state ``x``."""
    theta, flags, pr, points, Gflat, Ttail, Qtail, Ahead, Bhead, head, cov, e_m, n_if, gvec, Minv_sat = ma
    R, _ = rotation(x[3], x[4], x[5], False)
    r = x[:3].copy()
    sig, _, sh, _, _ = media(r, R, mv(R, head), points, n_if, pr)
    ab, _ = medium_coefficients(theta, Om, flags, pr[PR_OMFLOOR], False)
    Xa1, Xa2, Xb1, Xb2 = assemble(sig, sh, Gflat, Ttail, Qtail, Ahead, Bhead, False)
    return ab[0] * Xa1 + ab[2] * Xa2 + ab[1] * Xb1 + ab[3] * Xb2


@njit(cache=True)
def rhs(x, pm, M, Om, ma, want_jac, want_aux, g, J, aux):
    """ẋ = g(x, u, λ) into ``g`` (6,); ∂g/∂z into ``J`` (6, NZ) if want_jac; diagnostics into
    ``aux`` (N_AUX,) if want_aux.  ``ma`` is the model's tuple of arrays
    (theta, flags, pr, points, Gflat, Ttail, Qtail, Ahead, Bhead, head, cov, e_m, n_if, gvec, Minv_sat).  Returns a status code (OK, ERR_EULER, ERR_MAGNET)."""
    theta, flags, pr, points, Gflat, Ttail, Qtail, Ahead, Bhead, head, cov, e_m, n_if, gvec, Minv_sat = ma
    alpha, beta, gamma = x[3], x[4], x[5]
    cb = math.cos(beta)
    if abs(cb) < 1e-6:
        return ERR_EULER
    R, dR = rotation(alpha, beta, gamma, want_jac)
    r = x[:3].copy()
    m_mag = theta[5]
    hl = mv(R, head)
    em_l = mv(R, e_m)
    m = m_mag * em_l
    if flags[FL_POSMODE] == 1:
        pabs = pm + r
    else:
        pabs = pm.copy()
    d = r + hl - pabs
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    if not (dd >= pr[PR_MIND2]):  # also catches NaN
        return ERR_MAGNET
    B, dB_dd, dB_dM = dipole_field(d, M, want_jac or want_aux)
    if flags[FL_FORCE] != 0:
        F_m, dF_dd, dF_dM, dF_dm = dipole_force(d, M, m, want_jac)
    else:
        F_m = np.zeros(3)
        dF_dd = np.zeros((3, 3))
        dF_dM = np.zeros((3, 3))
        dF_dm = np.zeros((3, 3))
    tau_m = cross(m, B)
    tau = tau_m + cross(hl, F_m)

    # media: weights of the segments and of the head (saturated far from the plane)
    sig, dsig, sh, dsh, saturated = media(r, R, hl, points, n_if, pr)
    n_pts = points.shape[0]
    ab, Dab = medium_coefficients(theta, Om, flags, pr[PR_OMFLOOR], want_jac)
    a1, b1, a2, b2 = ab[0], ab[1], ab[2], ab[3]

    # gravity at the CoM, buoyancy at the CoV (or Eq. 5 as printed)
    rho_f = pr[PR_RHO1] + (pr[PR_RHO2] - pr[PR_RHO1]) * sh
    cvl = mv(R, cov)
    V = pr[PR_VOL]
    net = pr[PR_MASS] - rho_f * V
    F_g = net * gvec
    if flags[FL_PRINTED] != 0:
        fb = net * gvec
    else:
        fb = -rho_f * V * gvec
    tau = tau + cross(cvl, fb)
    F = F_m + F_g

    # resistance matrix M = a1 Xa1 + a2 Xa2 + b1 Xb1 + b2 Xb2 (body frame)
    cached = saturated and flags[FL_SATCACHE] != 0
    if want_jac or not cached:
        Xa1, Xa2, Xb1, Xb2 = assemble(sig, sh, Gflat, Ttail, Qtail, Ahead, Bhead, saturated)
    else:  # not needed: the one-medium inverse is cached
        Xa1 = Xa2 = Xb1 = Xb2 = Ttail
    if cached:
        Minv = Minv_sat[int(sh)].copy()
    else:
        Minv = np.ascontiguousarray(np.linalg.inv(a1 * Xa1 + a2 * Xa2 + b1 * Xb1 + b2 * Xb2))
    f6 = np.empty(6)
    f6[:3] = mv(R.T, F)
    f6[3:] = mv(R.T, tau)
    v = mv(Minv, f6)
    Ub = v[:3].copy()
    wb = v[3:].copy()
    U = mv(R, Ub)
    sa, ca = math.sin(alpha), math.cos(alpha)
    tb = math.tan(beta)
    tt = wb[1] * sa + wb[2] * ca
    g[0] = U[0]
    g[1] = U[1]
    g[2] = U[2]
    g[3] = wb[0] + tt * tb
    g[4] = wb[1] * ca - wb[2] * sa
    g[5] = tt / cb

    if want_aux:
        w_lab = mv(R, wb)
        aux[AUX_U:AUX_U + 3] = U
        aux[AUX_W:AUX_W + 3] = w_lab
        aux[AUX_B:AUX_B + 3] = B
        aux[AUX_FM:AUX_FM + 3] = F_m
        aux[AUX_TM:AUX_TM + 3] = tau_m
        aux[AUX_AXIS:AUX_AXIS + 3] = R[:, 0]
        aux[AUX_TAIL] = sig.mean()
        aux[AUX_HEADSIG] = sh
        aux[AUX_DBDD:AUX_DBDD + 9] = dB_dd.ravel()
        aux[AUX_DBDM:AUX_DBDM + 9] = dB_dM.ravel()
        aux[AUX_HEADV:AUX_HEADV + 3] = U + cross(w_lab, hl)

    if not want_jac:
        return OK

    # ---- exact Jacobian by forward propagation of partials (columns: z)
    Jhl = np.zeros((3, NZ))
    Jm = np.zeros((3, NZ))
    Jcvl = np.zeros((3, NZ))
    for k in range(3):
        Jhl[:, 3 + k] = mv(dR[k], head)
        Jm[:, 3 + k] = m_mag * mv(dR[k], e_m)
        Jcvl[:, 3 + k] = mv(dR[k], cov)
    Jm[:, ITH + 5] = em_l
    Jd = Jhl.copy()
    for i in range(3):
        if flags[FL_POSMODE] == 0:
            Jd[i, i] += 1.0
        Jd[i, 6 + i] -= 1.0
    JB = mm(dB_dd, Jd)
    JB[:, 9:12] += dB_dM
    JFm = mm(dF_dd, Jd) + mm(dF_dm, Jm)
    JFm[:, 9:12] += dF_dM
    Jtau = -mm(skew(B), Jm) + mm(skew(m), JB) - mm(skew(F_m), Jhl) + mm(skew(hl), JFm)
    Jsh = np.zeros(NZ)
    if dsh != 0.0:
        for i in range(3):
            Jsh[i] = dsh * n_if[i]
            Jsh[3 + i] = dsh * (n_if[0] * Jhl[0, 3 + i] + n_if[1] * Jhl[1, 3 + i] + n_if[2] * Jhl[2, 3 + i])
    JFg = np.zeros((3, NZ))
    drho = pr[PR_RHO2] - pr[PR_RHO1]
    for i in range(3):
        for c in range(NZ):
            JFg[i, c] = -V * gvec[i] * drho * Jsh[c]
    Jtau = Jtau - mm(skew(fb), Jcvl) + mm(skew(cvl), JFg)
    JF = JFm + JFg
    Jf6 = np.zeros((6, NZ))
    Jf6[:3] = mm(R.T, JF)
    Jf6[3:] = mm(R.T, Jtau)
    for k in range(3):
        Jf6[:3, 3 + k] += mv(dR[k].T, F)
        Jf6[3:, 3 + k] += mv(dR[k].T, tau)
    # (dM/dz) v without forming dM/dz
    xa1, xb1, xa2, xb2 = mv(Xa1, v), mv(Xb1, v), mv(Xa2, v), mv(Xb2, v)
    DMv = np.zeros((6, NZ))
    for i in range(6):
        for c in range(NZ):
            DMv[i, c] = xa1[i] * Dab[0, c] + xb1[i] * Dab[1, c] + xa2[i] * Dab[2, c] + xb2[i] * Dab[3, c]
    if not saturated:
        # positional part: Σ_i dσ_i/dz [(a2-a1) P(G_i) + (b2-b1) Q(G_i)] v + head term
        nR_d = np.empty((3, 3))  # n·(dR_k s) = (dR_kᵀ n)·s
        for k in range(3):
            nR_d[k] = vm(n_if, dR[k])
        Gv = mv(Gflat.reshape(n_pts * 6, 6), v).reshape(n_pts, 6)
        for i in range(n_pts):
            if dsig[i] == 0.0:
                continue
            Ds = np.empty(6)
            for j in range(3):
                Ds[j] = dsig[i] * n_if[j]
                Ds[3 + j] = dsig[i] * (nR_d[j, 0] * points[i, 0] + nR_d[j, 1] * points[i, 1]
                                       + nR_d[j, 2] * points[i, 2])
            # P(G_i) v: the translational block K_i v[:3] = G_i[:3,:3] v[:3]
            pv = np.zeros(6)
            for a in range(3):
                s = 0.0
                for b in range(3):
                    s += Gflat[i, 6 * a + b] * v[b]
                pv[a] = s
            for a in range(6):
                val = (a2 - a1) * pv[a] + (b2 - b1) * (Gv[i, a] - pv[a])
                for c in range(6):
                    DMv[a, c] += val * Ds[c]
        hv = mv((a2 - a1) * Ahead + (b2 - b1) * Bhead, v)
        for a in range(6):
            for c in range(6):
                DMv[a, c] += hv[a] * Jsh[c]
    Jv = mm(Minv, Jf6 - DMv)
    JU = mm(R, Jv[:3])
    for k in range(3):
        JU[:, 3 + k] += mv(dR[k], Ub)
    Jw = Jv[3:]
    J[0:3] = JU
    Ew = np.empty((3, 3))
    Ew[0, 0] = 1.0
    Ew[0, 1] = sa * tb
    Ew[0, 2] = ca * tb
    Ew[1, 0] = 0.0
    Ew[1, 1] = ca
    Ew[1, 2] = -sa
    Ew[2, 0] = 0.0
    Ew[2, 1] = sa / cb
    Ew[2, 2] = ca / cb
    J[3:6] = mm(Ew, Jw)
    dtt_da = wb[1] * ca - wb[2] * sa
    J[3, 3] += dtt_da * tb
    J[3, 4] += tt / (cb * cb)
    J[4, 3] += -wb[1] * sa - wb[2] * ca
    J[5, 3] += dtt_da / cb
    J[5, 4] += tt * tb / cb
    return OK


@njit(cache=True)
def rodrigues(phi):
    th = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = skew(phi)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * mm(K, K)
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / (th * th) * mm(K, K)


@njit(cache=True)
def left_jacobian(phi):
    th = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    K = skew(phi)
    if th < 1e-5:
        return np.eye(3) + 0.5 * K + mm(K, K) / 6.0
    return np.eye(3) + (1.0 - math.cos(th)) / (th * th) * K + (th - math.sin(th)) / (th * th * th) * mm(K, K)


@njit(cache=True)
def magnet_at(tau, pos, vel, M0, Om, dpos, dvel, dM0, dOm, want_d, pm, M, dU):
    """The magnet after ``tau`` s of uniform motion and spin: p_m, M into ``pm``, ``M``; with
    ``want_d`` d(p_m, M, Ω)/d(f, p, moment) into ``dU`` (9, 3):
    dM = Rot dM0 − τ [M]x J_l(τΩ) dΩ."""
    phi = Om * tau
    Rot = rodrigues(phi)
    M[:] = mv(Rot, M0)
    pm[:] = pos + vel * tau
    if want_d:
        dU[0:3] = dpos + tau * dvel
        dMt = mm(Rot, dM0)
        if tau != 0.0:
            dMt = dMt - tau * mm(mm(skew(M), left_jacobian(phi)), dOm)
        dU[3:6] = dMt
        dU[6:9] = dOm


@njit(cache=True)
def _aug(x, S, pm, M, Om, dU, sens, ma, gx, gS, J, aux):
    act_q, act_col, pl_zcol, pl_col = sens
    want = S.shape[1] > 0
    st = rhs(x, pm, M, Om, ma, want, False, gx, J, aux)
    if st != OK or not want:
        return st
    A = J[:, :6]
    gS[:, :] = mm(A, S)
    if act_q.shape[0] > 0:
        Ju = mm(J[:, 6:15], dU)
        for i in range(act_q.shape[0]):
            gS[:, act_col[i]] += Ju[:, act_q[i]]
    for i in range(pl_zcol.shape[0]):
        gS[:, pl_col[i]] += J[:, pl_zcol[i]]
    return OK


@njit(cache=True)
def advance(x, S, n, dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, sens, ma):
    """``n`` RK4 steps of ``dt`` of [x, S] in place, the magnet moving uniformly from the step
    start.  Returns (status, substep reached)."""
    k = S.shape[1]
    want_d = sens[0].shape[0] > 0
    J = np.zeros((6, NZ))
    aux = np.zeros(N_AUX)
    pm0, M_0, dU0 = np.empty(3), np.empty(3), np.zeros((9, 3))
    pmh, M_h, dUh = np.empty(3), np.empty(3), np.zeros((9, 3))
    pm1, M_1, dU1 = np.empty(3), np.empty(3), np.zeros((9, 3))
    k1x, k2x, k3x, k4x = np.empty(6), np.empty(6), np.empty(6), np.empty(6)
    k1s, k2s, k3s, k4s = np.empty((6, k)), np.empty((6, k)), np.empty((6, k)), np.empty((6, k))
    magnet_at(0.0, pos, vel, M0, Om, dpos, dvel, dM0, dOm, want_d, pm1, M_1, dU1)
    for step in range(n):
        t0 = step * dt
        pm0[:] = pm1
        M_0[:] = M_1
        dU0[:, :] = dU1
        magnet_at(t0 + 0.5 * dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, want_d, pmh, M_h, dUh)
        magnet_at(t0 + dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, want_d, pm1, M_1, dU1)
        st = _aug(x, S, pm0, M_0, Om, dU0, sens, ma,
                  k1x, k1s, J, aux)
        if st != OK:
            return st, step
        st = _aug(x + 0.5 * dt * k1x, S + 0.5 * dt * k1s, pmh, M_h, Om, dUh, sens, ma,
                  k2x, k2s, J, aux)
        if st != OK:
            return st, step
        st = _aug(x + 0.5 * dt * k2x, S + 0.5 * dt * k2s, pmh, M_h, Om, dUh, sens, ma,
                  k3x, k3s, J, aux)
        if st != OK:
            return st, step
        st = _aug(x + dt * k3x, S + dt * k3s, pm1, M_1, Om, dU1, sens, ma,
                  k4x, k4s, J, aux)
        if st != OK:
            return st, step
        for i in range(6):
            x[i] += dt / 6.0 * (k1x[i] + 2.0 * k2x[i] + 2.0 * k3x[i] + k4x[i])
        if k > 0:
            S += dt / 6.0 * (k1s + 2.0 * k2s + 2.0 * k3s + k4s)
        for i in range(6):
            if not math.isfinite(x[i]):
                return 3, step
    return OK, n
