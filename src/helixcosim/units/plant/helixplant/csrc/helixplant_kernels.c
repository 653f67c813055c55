/* helixplant_kernels.c: see helixplant_kernels.h.
 *
 * Every derivative is hand-derived (the formulas are in the comments) and checked in the tests
 * against central differences, against the numba kernels this file replaced (stored reference
 * trajectories, tests/test_kernels_reference.py) and against closed forms.
 * One file on purpose (about 800 lines): the plant's whole right-hand side, its Jacobian and
 * the integrator are one translation unit, the native core a plant FMU without Python would
 * compile, and its static helpers inline across it.
 * Small dense matrices are row-major with explicit loops: at 3 x 3 and 6 x 20 a BLAS call costs
 * more than the arithmetic.  The order of the floating-point operations follows the numba
 * kernels', so the two agree to round-off.
 */
#include "helixplant_kernels.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define NZ HP_NZ
#define ITH HP_ITH
#define K_MU 1e-7 /* mu0 / (4 pi) [T m / A] */

int hp_abi_version(void) { return HP_ABI_VERSION; }

/* ------------------------------------------------------------------ small linear algebra */

/* C (n x m) = A (n x k, row stride lda) B (k x m, row stride ldb); C has row stride m. */
static void mm(int n, int k, int m, const double *A, int lda, const double *B, int ldb, double *C)
{
    memset(C, 0, sizeof(double) * (size_t)(n * m));
    for (int i = 0; i < n; i++)
        for (int j = 0; j < k; j++) {
            double a = A[i * lda + j];
            if (a != 0.0)
                for (int c = 0; c < m; c++) C[i * m + c] += a * B[j * ldb + c];
        }
}

/* C (n x m) = Aᵀ B with A (k x n, stride lda), B (k x m, stride ldb). */
static void mtm(int n, int k, int m, const double *A, int lda, const double *B, int ldb, double *C)
{
    memset(C, 0, sizeof(double) * (size_t)(n * m));
    for (int i = 0; i < n; i++)
        for (int j = 0; j < k; j++) {
            double a = A[j * lda + i];
            if (a != 0.0)
                for (int c = 0; c < m; c++) C[i * m + c] += a * B[j * ldb + c];
        }
}

/* y (n) = A (n x k, stride lda) x */
static void mv(int n, int k, const double *A, int lda, const double *x, double *y)
{
    for (int i = 0; i < n; i++) {
        double s = 0.0;
        for (int j = 0; j < k; j++) s += A[i * lda + j] * x[j];
        y[i] = s;
    }
}

/* y (k) = x (n) A (n x k, stride lda), i.e. Aᵀ x */
static void vm(int n, int k, const double *x, const double *A, int lda, double *y)
{
    for (int j = 0; j < k; j++) y[j] = 0.0;
    for (int i = 0; i < n; i++) {
        double xi = x[i];
        if (xi != 0.0)
            for (int j = 0; j < k; j++) y[j] += xi * A[i * lda + j];
    }
}

static void skew(const double *v, double *S)
{
    S[0] = 0.0;   S[1] = -v[2]; S[2] = v[1];
    S[3] = v[2];  S[4] = 0.0;   S[5] = -v[0];
    S[6] = -v[1]; S[7] = v[0];  S[8] = 0.0;
}

static void cross(const double *a, const double *b, double *out)
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* The inverse of a 6 x 6 matrix by LU with partial pivoting; 0 if singular. */
static int inv6(const double *A, double *out)
{
    double a[36];
    int piv[6];
    memcpy(a, A, sizeof a);
    for (int i = 0; i < 6; i++) piv[i] = i;
    for (int c = 0; c < 6; c++) {
        int p = c;
        double best = fabs(a[c * 6 + c]);
        for (int r = c + 1; r < 6; r++)
            if (fabs(a[r * 6 + c]) > best) { best = fabs(a[r * 6 + c]); p = r; }
        if (!(best > 0.0)) return 0; /* also catches NaN */
        if (p != c) {
            for (int j = 0; j < 6; j++) { double t = a[c * 6 + j]; a[c * 6 + j] = a[p * 6 + j]; a[p * 6 + j] = t; }
            int t = piv[c]; piv[c] = piv[p]; piv[p] = t;
        }
        for (int r = c + 1; r < 6; r++) {
            double f = a[r * 6 + c] / a[c * 6 + c];
            a[r * 6 + c] = f;
            for (int j = c + 1; j < 6; j++) a[r * 6 + j] -= f * a[c * 6 + j];
        }
    }
    for (int col = 0; col < 6; col++) { /* solve L U x = P e_col */
        double y[6];
        for (int i = 0; i < 6; i++) {
            double s = (piv[i] == col) ? 1.0 : 0.0;
            for (int j = 0; j < i; j++) s -= a[i * 6 + j] * y[j];
            y[i] = s;
        }
        for (int i = 5; i >= 0; i--) {
            double s = y[i];
            for (int j = i + 1; j < 6; j++) s -= a[i * 6 + j] * y[j];
            y[i] = s / a[i * 6 + i];
        }
        for (int i = 0; i < 6; i++) out[i * 6 + col] = y[i];
    }
    return 1;
}

/* ------------------------------------------------------------------ kinematics and field */

/* R = Rz(c) Ry(b) Rx(a); dR/da = R [e_x]x, dR/db = R [Rx(a)ᵀ e_y]x, dR/dc = [e_z]x R. */
void hp_rotation(double a, double b, double c, int want_d, double *R, double *dR)
{
    double ca = cos(a), sa = sin(a), cb = cos(b), sb = sin(b), cc = cos(c), sc = sin(c);
    R[0] = cc * cb;
    R[1] = cc * sb * sa - sc * ca;
    R[2] = cc * sb * ca + sc * sa;
    R[3] = sc * cb;
    R[4] = sc * sb * sa + cc * ca;
    R[5] = sc * sb * ca - cc * sa;
    R[6] = -sb;
    R[7] = cb * sa;
    R[8] = cb * ca;
    if (!dR) return;
    memset(dR, 0, sizeof(double) * 27);
    if (!want_d) return;
    double Kx[9] = {0, 0, 0, 0, 0, -1.0, 0, 1.0, 0};
    double Ky[9] = {0, sa, ca, -sa, 0, 0, -ca, 0, 0};
    double Kz[9] = {0, -1.0, 0, 1.0, 0, 0, 0, 0, 0};
    mm(3, 3, 3, R, 3, Kx, 3, dR);
    mm(3, 3, 3, R, 3, Ky, 3, dR + 9);
    mm(3, 3, 3, Kz, 3, R, 3, dR + 18);
}

/* B = mu0/(4 pi)[3(M.d)d/r^5 - M/r^3]; dB/dd = mu0/(4 pi)[3(d Mᵀ + M dᵀ + (M.d)I)/r^5
 * - 15(M.d)d dᵀ/r^7]; dB/dM = mu0/(4 pi)[3 d dᵀ/r^5 - I/r^3]. */
void hp_dipole_field(const double *d, const double *M, int want_jac, double *B, double *dB_dd,
                     double *dB_dM)
{
    double r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    double r = sqrt(r2);
    double r3 = r2 * r, r5 = r3 * r2, r7 = r5 * r2;
    double Md = M[0] * d[0] + M[1] * d[1] + M[2] * d[2];
    for (int i = 0; i < 3; i++) B[i] = K_MU * (3.0 * Md * d[i] / r5 - M[i] / r3);
    if (dB_dd) memset(dB_dd, 0, sizeof(double) * 9);
    if (dB_dM) memset(dB_dM, 0, sizeof(double) * 9);
    if (!want_jac) return;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double dij = (i == j) ? 1.0 : 0.0;
            dB_dd[i * 3 + j] = K_MU * (3.0 * (d[i] * M[j] + M[i] * d[j] + Md * dij) / r5
                                       - 15.0 * Md * d[i] * d[j] / r7);
            dB_dM[i * 3 + j] = K_MU * (3.0 * d[i] * d[j] / r5 - dij / r3);
        }
}

/* F = grad(m.B) = k[((M.d)m + (m.d)M + (M.m)d)/r^5 - 5(M.d)(m.d)d/r^7], k = 3 mu0/(4 pi), and
 * dF/dd = k[(m Mᵀ + M mᵀ + (M.m)I)/r^5 - 5 lin dᵀ/r^7 - 5(d((m.d)M + (M.d)m)ᵀ + (M.d)(m.d)I)/r^7
 *           + 35(M.d)(m.d)d dᵀ/r^9],  dF/dM = k[(m dᵀ + (m.d)I + d mᵀ)/r^5 - 5(m.d)d dᵀ/r^7]
 * (and M <-> m for dF/dm). */
void hp_dipole_force(const double *d, const double *M, const double *m, int want_jac,
                     double *F, double *dF_dd, double *dF_dM, double *dF_dm)
{
    double r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    double r = sqrt(r2);
    double r5 = r2 * r2 * r, r7 = r5 * r2, r9 = r7 * r2;
    double Md = M[0] * d[0] + M[1] * d[1] + M[2] * d[2];
    double md = m[0] * d[0] + m[1] * d[1] + m[2] * d[2];
    double Mm = M[0] * m[0] + M[1] * m[1] + M[2] * m[2];
    double k = 3.0 * K_MU;
    double lin[3];
    for (int i = 0; i < 3; i++) lin[i] = Md * m[i] + md * M[i] + Mm * d[i];
    for (int i = 0; i < 3; i++) F[i] = k * (lin[i] / r5 - 5.0 * Md * md * d[i] / r7);
    if (dF_dd) memset(dF_dd, 0, sizeof(double) * 9);
    if (dF_dM) memset(dF_dM, 0, sizeof(double) * 9);
    if (dF_dm) memset(dF_dm, 0, sizeof(double) * 9);
    if (!want_jac) return;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double dij = (i == j) ? 1.0 : 0.0;
            dF_dd[i * 3 + j] = k * ((m[i] * M[j] + M[i] * m[j] + Mm * dij) / r5
                                    - 5.0 * lin[i] * d[j] / r7
                                    - 5.0 * (d[i] * (md * M[j] + Md * m[j]) + Md * md * dij) / r7
                                    + 35.0 * Md * md * d[i] * d[j] / r9);
            dF_dM[i * 3 + j] = k * ((m[i] * d[j] + md * dij + d[i] * m[j]) / r5
                                    - 5.0 * md * d[i] * d[j] / r7);
            dF_dm[i * 3 + j] = k * ((M[i] * d[j] + Md * dij + d[i] * M[j]) / r5
                                    - 5.0 * Md * d[i] * d[j] / r7);
        }
}

/* ------------------------------------------------------------------ media */

/* sigma = (1 + tanh(d/w))/2 and dsigma/dd (a sharp step with zero derivative when w = 0). */
static void smooth_step(double d, double width, double *s, double *ds)
{
    if (width <= 0.0) {
        *s = d > 0.0 ? 1.0 : 0.0;
        *ds = 0.0;
        return;
    }
    double th = tanh(d / width);
    *s = 0.5 * (1.0 + th);
    *ds = 0.5 * (1.0 - th * th) / width;
}

/* The gel (flags[HP_FL_GEL]): a Rayleigh dissipation per segment and for the head,
 *   R_i = 1/2 [eta_s u_iᵀ K_i u_i + (eta_r - eta_s) ũ_iᵀ K_i ũ_i],
 * u_i the segment's velocity, ũ_i its velocity in the same motion less the spin about the
 * robot's own axis (the line through ma->axis along e1): every motion is resisted viscously
 * (eta_s = eta_gel), and the motion that displaces the body into fresh gel - translation and
 * tilt, not the spin in place - also elastically, through the Kelvin-Voigt magnitude
 * eta_r = sqrt(eta_gel^2 + (E/(3 w))^2) at the robot's own spin rate w = |omega_b . e1|
 * (floored at pr[HP_PR_OMFLOOR]).  Summed over the body, with p = (c x e1, e1) the twist of a
 * unit spin about the axis (c = ma->axis) and Q = I - p e3ᵀ (e3: the omega_1 slot), the
 * medium-2 resistance is eta_s W2 + (eta_r - eta_s) Qᵀ W2 Q: symmetric, positive definite
 * whenever W2 is and eta_r >= eta_s, and independent of the reference point (p is the
 * twist of a line of the body, so a change of reference point maps M to Tᵀ M T).  A
 * Newtonian medium 2 is eta_s = eta_r = eta2.
 *
 * es, er and their partials D_es, D_er (NZ each) at fixed spin rate s, *der_ds = d er / d s. */
static void medium2(const double *theta, const int64_t *flags, double om_floor, double s,
                    double *es, double *er, double *D_es, double *D_er, double *der_ds)
{
    memset(D_es, 0, sizeof(double) * NZ);
    memset(D_er, 0, sizeof(double) * NZ);
    *der_ds = 0.0;
    if (flags[HP_FL_GEL] == 0) {
        *es = theta[1];
        *er = theta[1];
        D_es[ITH + 1] = 1.0;
        D_er[ITH + 1] = 1.0;
        return;
    }
    double eg = theta[2], E = theta[3];
    double w = fabs(s);
    int above = w > om_floor;
    if (!above) w = om_floor;
    double el = E / (3.0 * w);
    double h = sqrt(eg * eg + el * el);
    *es = eg;
    *er = h;
    D_es[ITH + 2] = 1.0;
    D_er[ITH + 2] = eg / h;
    D_er[ITH + 3] = el / (3.0 * w * h);
    if (above) *der_ds = -(el * el) / (h * w) * (s > 0.0 ? 1.0 : -1.0);
}

/* M = eta1 W1 + er W2 + (es - er)(q e3ᵀ + e3 qᵀ - beta e3 e3ᵀ), q = W2 p, beta = pᵀ q. */
static void form_M(double eta1, double es, double er, const double *W1, const double *W2,
                   const double *q, double beta, double *M)
{
    double d = es - er;
    for (int p = 0; p < 36; p++) M[p] = eta1 * W1[p] + er * W2[p];
    for (int i = 0; i < 6; i++) {
        M[i * 6 + 3] += d * q[i];
        M[3 * 6 + i] += d * q[i];
    }
    M[3 * 6 + 3] -= d * beta;
}

/* y = (d/d er) M v = Qᵀ W2 Q v = W2 v - q v3 - e3 (q.v) + beta v3 e3. */
static void dM_der_v(const double *W2, const double *q, double beta, const double *v, double *y)
{
    mv(6, 6, W2, 6, v, y);
    double qv = 0.0;
    for (int i = 0; i < 6; i++) { y[i] -= q[i] * v[3]; qv += q[i] * v[i]; }
    y[3] += beta * v[3] - qv;
}

/* p = (c x e1, e1): the twist about the reference point of a unit spin about the axis. */
static void spin_twist(const hp_model *ma, double *p)
{
    const double *c = ma->axis;
    p[0] = 0.0; p[1] = c[2]; p[2] = -c[1]; p[3] = 1.0; p[4] = 0.0; p[5] = 0.0;
}

static void twist_weights(const double *W, const double *p, double *q, double *beta)
{
    mv(6, 6, W, 6, p, q);
    *beta = 0.0;
    for (int i = 0; i < 6; i++) *beta += p[i] * q[i];
}

/* Medium-2 weights sig of the segments and sh of the head, their derivatives with respect to
 * the signed distance; returns whether all are saturated (robot wholly on one side). */
static int media(const hp_model *ma, const double *r, const double *R, const double *hl,
                 double *sig, double *dsig, double *sh, double *dsh)
{
    const double *pr = ma->pr, *n = ma->n_if, *pts = ma->points;
    double width = pr[HP_PR_WIDTH], c_if = pr[HP_PR_C];
    int64_t np = ma->n_pts;
    double dc = r[0] * n[0] + r[1] * n[1] + r[2] * n[2] - c_if;
    if (fabs(dc) > pr[HP_PR_SAT]) {
        double side = dc > 0.0 ? 1.0 : 0.0;
        for (int64_t i = 0; i < np; i++) { sig[i] = side; dsig[i] = 0.0; }
        *sh = side;
        *dsh = 0.0;
        return 1;
    }
    double nR[3]; /* n.(R s) = (Rᵀ n).s */
    vm(3, 3, n, R, 3, nR);
    for (int64_t i = 0; i < np; i++) {
        double di = dc + nR[0] * pts[3 * i] + nR[1] * pts[3 * i + 1] + nR[2] * pts[3 * i + 2];
        smooth_step(di, width, &sig[i], &dsig[i]);
    }
    smooth_step(dc + n[0] * hl[0] + n[1] * hl[1] + n[2] * hl[2], width, sh, dsh);
    return 0;
}

/* W1, W2: the per-unit-viscosity resistance of what is in medium 1 and in medium 2 (the tail
 * segments weighted by their medium, and the head).  When every weight is saturated (all
 * equal to sh) W2 is sh times the whole robot. */
static void assemble(const hp_model *ma, const double *sig, double sh, int saturated,
                     double *W1, double *W2)
{
    if (saturated) {
        for (int p = 0; p < 36; p++) W2[p] = sh * (ma->Wtail[p] + ma->Whead[p]);
    } else {
        vm((int)ma->n_pts, 36, sig, ma->Gflat, 36, W2);
        for (int p = 0; p < 36; p++) W2[p] += sh * ma->Whead[p];
    }
    for (int p = 0; p < 36; p++) W1[p] = ma->Wtail[p] + ma->Whead[p] - W2[p];
}

int hp_resistance_body(const hp_model *ma, const double *x, double spin, double *out)
{
    double R[9], hl[3], W1[36], W2[36], pt[6], q[6], beta, es, er, der, sh, dsh;
    double D[2 * NZ];
    double *sig = malloc(sizeof(double) * (size_t)(2 * ma->n_pts + 1));
    if (!sig) return HP_ERR_NOMEM;
    hp_rotation(x[3], x[4], x[5], 0, R, NULL);
    mv(3, 3, R, 3, ma->head, hl);
    media(ma, x, R, hl, sig, sig + ma->n_pts, &sh, &dsh);
    assemble(ma, sig, sh, 0, W1, W2);
    medium2(ma->theta, ma->flags, ma->pr[HP_PR_OMFLOOR], spin, &es, &er, D, D + NZ, &der);
    spin_twist(ma, pt);
    twist_weights(W2, pt, q, &beta);
    form_M(ma->theta[0], es, er, W1, W2, q, beta, out);
    free(sig);
    return HP_OK;
}

/* ------------------------------------------------------------------ right-hand side */

/* work: 2 n_pts doubles (the segments' weights and their derivatives). */
static int rhs_impl(const hp_model *ma, const double *x, const double *pm, const double *M,
                    const double *Om, int want_jac, int want_aux, double *g, double *J,
                    double *aux, double *work)
{
    const double *theta = ma->theta, *pr = ma->pr, *pts = ma->points, *n_if = ma->n_if;
    const int64_t *flags = ma->flags;
    const int64_t np = ma->n_pts;
    double alpha = x[3], beta = x[4], gamma = x[5];
    double cb = cos(beta);
    if (fabs(cb) < 1e-6) return HP_ERR_EULER;
    double R[9], dR[27];
    hp_rotation(alpha, beta, gamma, want_jac, R, dR);
    const double r[3] = {x[0], x[1], x[2]};
    double m_mag = theta[4];
    double hl[3], em_l[3], m[3], pabs[3], d[3];
    mv(3, 3, R, 3, ma->head, hl);
    mv(3, 3, R, 3, ma->e_m, em_l);
    for (int i = 0; i < 3; i++) m[i] = m_mag * em_l[i];
    for (int i = 0; i < 3; i++) pabs[i] = flags[HP_FL_POSMODE] == 1 ? pm[i] + r[i] : pm[i];
    for (int i = 0; i < 3; i++) d[i] = r[i] + hl[i] - pabs[i];
    double dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
    if (!(dd >= pr[HP_PR_MIND2])) return HP_ERR_MAGNET; /* also catches NaN */
    double B[3], dB_dd[9], dB_dM[9];
    hp_dipole_field(d, M, want_jac || want_aux, B, dB_dd, dB_dM);
    double F_m[3] = {0, 0, 0}, dF_dd[9] = {0}, dF_dM[9] = {0}, dF_dm[9] = {0};
    if (flags[HP_FL_FORCE] != 0) hp_dipole_force(d, M, m, want_jac, F_m, dF_dd, dF_dM, dF_dm);
    double tau_m[3], tau[3], tmp[3];
    cross(m, B, tau_m);
    cross(hl, F_m, tmp);
    for (int i = 0; i < 3; i++) tau[i] = tau_m[i] + tmp[i];

    /* media: weights of the segments and of the head (saturated far from the plane) */
    double *sig = work, *dsig = work + np, sh, dsh;
    int saturated = media(ma, r, R, hl, sig, dsig, &sh, &dsh);

    /* gravity at the CoM, buoyancy at the CoV (or Eq. 5 as printed) */
    double rho_f = pr[HP_PR_RHO1] + (pr[HP_PR_RHO2] - pr[HP_PR_RHO1]) * sh;
    double cvl[3], F_g[3], fb[3], F[3];
    mv(3, 3, R, 3, ma->cov, cvl);
    double V = pr[HP_PR_VOL];
    double net = pr[HP_PR_MASS] - rho_f * V;
    for (int i = 0; i < 3; i++) {
        F_g[i] = net * ma->gvec[i];
        fb[i] = flags[HP_FL_PRINTED] != 0 ? net * ma->gvec[i] : -rho_f * V * ma->gvec[i];
    }
    cross(cvl, fb, tmp);
    for (int i = 0; i < 3; i++) {
        tau[i] = tau[i] + tmp[i];
        F[i] = F_m[i] + F_g[i];
    }

    /* resistance matrix M(s) = eta1 W1 + er W2 + (es - er)(q e3ᵀ + e3 qᵀ - bq e3 e3ᵀ) (body
     * frame); in the gel er depends on the robot's own spin rate s = v[3], which the balance
     * M(s) v = f gives: Newton on h(s) = v3(s) - s, dv/ds = -M⁻¹ (dM/der) v der/ds */
    double f6[6], v[6], Ub[3], wb[3], U[3];
    vm(3, 3, F, R, 3, f6);       /* Rᵀ F */
    vm(3, 3, tau, R, 3, f6 + 3); /* Rᵀ tau */
    double eta1 = theta[0], es, er, der = 0.0, D_es[NZ], D_er[NZ];
    double W1[36], W2[36], Minv[36], pt[6], q[6] = {0}, bq = 0.0, Nv[6], wv[6];
    int cached = saturated && ((flags[HP_FL_SATCACHE] >> (int)sh) & 1) != 0;
    int iterate = flags[HP_FL_GEL] != 0 && !(saturated && sh == 0.0);
    if (want_jac || !cached) {
        assemble(ma, sig, sh, saturated, W1, W2);
        spin_twist(ma, pt);
        twist_weights(W2, pt, q, &bq);
    }
    double spin = 0.0;
    if (iterate) spin = Om[0] * R[0] + Om[1] * R[3] + Om[2] * R[6]; /* guess: in step with the field */
    /* h(s) = v3(s) - s is continuous and v3 bounded, so h has a root; Newton, kept inside the
     * bracket [lo, hi] (h(lo) > 0 > h(hi)) the iterates have found, bisecting when a Newton
     * step leaves it, and stepping towards the root's side (s + 2^k h, the first one the
     * fixed-point step s = v3) while one side is still open.  Converged: |h| at round-off
     * (1e-14 relative), a Newton step below 1e-13 relative, |h| no longer shrinking once
     * below 1e-8 relative, or a
     * bracket narrower than 1e-12 relative (an ill-conditioned M limits how well v3 is known,
     * and where the spin feeds back on itself strongly dh/ds is small). */
    int converged = 0;
    double res_prev = INFINITY, lo = -INFINITY, hi = INFINITY, grow = 1.0;
    for (int it = 0; it < 100; it++) {
        medium2(theta, flags, pr[HP_PR_OMFLOOR], spin, &es, &er, D_es, D_er, &der);
        if (cached) {
            memcpy(Minv, ma->Minv_sat + 36 * (int)sh, sizeof Minv);
        } else {
            double Mb[36];
            form_M(eta1, es, er, W1, W2, q, bq, Mb);
            if (!inv6(Mb, Minv)) return HP_ERR_SINGULAR;
        }
        mv(6, 6, Minv, 6, f6, v);
        if (!iterate) { converged = 1; break; }
        double res = v[3] - spin;
        double scale = fabs(spin) + pr[HP_PR_OMFLOOR];
        dM_der_v(W2, q, bq, v, Nv);
        mv(6, 6, Minv, 6, Nv, wv);
        double dh = -wv[3] * der - 1.0; /* dh/ds (near 0 when the spin feeds back strongly) */
        double step = dh != 0.0 ? -res / dh : NAN;
        if (fabs(res) <= 1e-14 * scale || fabs(step) <= 1e-13 * scale
            || (fabs(res) <= 1e-8 * scale && fabs(res) >= 0.5 * res_prev)) { converged = 1; break; }
        res_prev = fabs(res);
        if (res > 0.0) lo = spin; else hi = spin;
        double next = spin + step;
        if (!(next > lo && next < hi)) { /* outside the bracket, or NaN */
            if (isfinite(lo) && isfinite(hi)) {
                next = 0.5 * (lo + hi);
            } else { /* towards the open side, in growing steps: h < 0 beyond max |v3| */
                next = spin + grow * res;
                grow *= 2.0;
            }
        }
        if (isfinite(lo) && isfinite(hi) && hi - lo <= 1e-12 * scale) {
            converged = 1; /* the root is bracketed as tightly as v3 is known */
            break;
        }
        if (next == spin) break;
        spin = next;
    }
    if (!converged) return HP_ERR_GEL;
    for (int i = 0; i < 3; i++) { Ub[i] = v[i]; wb[i] = v[3 + i]; }
    mv(3, 3, R, 3, Ub, U);
    double sa = sin(alpha), ca = cos(alpha), tb = tan(beta);
    double tt = wb[1] * sa + wb[2] * ca;
    g[0] = U[0];
    g[1] = U[1];
    g[2] = U[2];
    g[3] = wb[0] + tt * tb;
    g[4] = wb[1] * ca - wb[2] * sa;
    g[5] = tt / cb;

    if (want_aux) {
        double w_lab[3], whl[3], s = 0.0;
        mv(3, 3, R, 3, wb, w_lab);
        for (int i = 0; i < 3; i++) {
            aux[HP_AUX_U + i] = U[i];
            aux[HP_AUX_W + i] = w_lab[i];
            aux[HP_AUX_B + i] = B[i];
            aux[HP_AUX_FM + i] = F_m[i];
            aux[HP_AUX_TM + i] = tau_m[i];
            aux[HP_AUX_AXIS + i] = R[3 * i];
        }
        for (int64_t i = 0; i < np; i++) s += sig[i];
        aux[HP_AUX_TAIL] = s / (double)np;
        aux[HP_AUX_HEADSIG] = sh;
        aux[HP_AUX_ETAR] = er;
        for (int p = 0; p < 9; p++) {
            aux[HP_AUX_DBDD + p] = dB_dd[p];
            aux[HP_AUX_DBDM + p] = dB_dM[p];
        }
        cross(w_lab, hl, whl);
        for (int i = 0; i < 3; i++) aux[HP_AUX_HEADV + i] = U[i] + whl[i];
    }
    if (!want_jac) return HP_OK;

    /* ---- exact Jacobian by forward propagation of partials (columns: z) */
    double Jhl[3 * NZ] = {0}, Jm[3 * NZ] = {0}, Jcvl[3 * NZ] = {0}, Jd[3 * NZ];
    for (int k = 0; k < 3; k++) {
        double c1[3], c2[3], c3[3];
        mv(3, 3, dR + 9 * k, 3, ma->head, c1);
        mv(3, 3, dR + 9 * k, 3, ma->e_m, c2);
        mv(3, 3, dR + 9 * k, 3, ma->cov, c3);
        for (int i = 0; i < 3; i++) {
            Jhl[i * NZ + 3 + k] = c1[i];
            Jm[i * NZ + 3 + k] = m_mag * c2[i];
            Jcvl[i * NZ + 3 + k] = c3[i];
        }
    }
    for (int i = 0; i < 3; i++) Jm[i * NZ + ITH + 4] = em_l[i];
    memcpy(Jd, Jhl, sizeof Jd);
    for (int i = 0; i < 3; i++) {
        if (flags[HP_FL_POSMODE] == 0) Jd[i * NZ + i] += 1.0;
        Jd[i * NZ + 6 + i] -= 1.0;
    }
    double JB[3 * NZ], JFm[3 * NZ], T1[3 * NZ], Jtau[3 * NZ], S3[9];
    mm(3, 3, NZ, dB_dd, 3, Jd, NZ, JB);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) JB[i * NZ + 9 + j] += dB_dM[i * 3 + j];
    mm(3, 3, NZ, dF_dd, 3, Jd, NZ, JFm);
    mm(3, 3, NZ, dF_dm, 3, Jm, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) JFm[p] += T1[p];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) JFm[i * NZ + 9 + j] += dF_dM[i * 3 + j];
    /* Jtau = -[B]x Jm + [m]x JB - [F_m]x Jhl + [hl]x JFm */
    skew(B, S3);
    mm(3, 3, NZ, S3, 3, Jm, NZ, Jtau);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = -Jtau[p];
    skew(m, S3);
    mm(3, 3, NZ, S3, 3, JB, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = Jtau[p] + T1[p];
    skew(F_m, S3);
    mm(3, 3, NZ, S3, 3, Jhl, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = Jtau[p] - T1[p];
    skew(hl, S3);
    mm(3, 3, NZ, S3, 3, JFm, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = Jtau[p] + T1[p];
    double Jsh[NZ] = {0};
    if (dsh != 0.0)
        for (int i = 0; i < 3; i++) {
            Jsh[i] = dsh * n_if[i];
            Jsh[3 + i] = dsh * (n_if[0] * Jhl[0 * NZ + 3 + i] + n_if[1] * Jhl[1 * NZ + 3 + i]
                                + n_if[2] * Jhl[2 * NZ + 3 + i]);
        }
    double JFg[3 * NZ], JF[3 * NZ];
    double drho = pr[HP_PR_RHO2] - pr[HP_PR_RHO1];
    for (int i = 0; i < 3; i++)
        for (int c = 0; c < NZ; c++) JFg[i * NZ + c] = -V * ma->gvec[i] * drho * Jsh[c];
    skew(fb, S3);
    mm(3, 3, NZ, S3, 3, Jcvl, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = Jtau[p] - T1[p];
    skew(cvl, S3);
    mm(3, 3, NZ, S3, 3, JFg, NZ, T1);
    for (int p = 0; p < 3 * NZ; p++) Jtau[p] = Jtau[p] + T1[p];
    for (int p = 0; p < 3 * NZ; p++) JF[p] = JFm[p] + JFg[p];
    double Jf6[6 * NZ];
    mtm(3, 3, NZ, R, 3, JF, NZ, Jf6);
    mtm(3, 3, NZ, R, 3, Jtau, NZ, Jf6 + 3 * NZ);
    for (int k = 0; k < 3; k++) {
        double c1[3], c2[3];
        vm(3, 3, F, dR + 9 * k, 3, c1);
        vm(3, 3, tau, dR + 9 * k, 3, c2);
        for (int i = 0; i < 3; i++) {
            Jf6[i * NZ + 3 + k] += c1[i];
            Jf6[(3 + i) * NZ + 3 + k] += c2[i];
        }
    }
    /* (dM/dz) v at fixed spin rate, without forming dM/dz */
    double w1v[6], DMv[6 * NZ], yes[6];
    mv(6, 6, W1, 6, v, w1v);
    dM_der_v(W2, q, bq, v, Nv);
    mv(6, 6, W2, 6, v, yes);
    for (int i = 0; i < 6; i++) yes[i] -= Nv[i]; /* (dM/des) v = (W2 - Qᵀ W2 Q) v */
    for (int i = 0; i < 6; i++)
        for (int c = 0; c < NZ; c++)
            DMv[i * NZ + c] = yes[i] * D_es[c] + Nv[i] * D_er[c];
    for (int i = 0; i < 6; i++) DMv[i * NZ + ITH] += w1v[i];
    if (!saturated) {
        /* positional part: sum_i dsig_i/dz (dM/dsig_i) v + the head's; dM/dsig_i v =
         * (er - eta1) G_i v + (es - er)(q_i v3 + e3 (q_i.v - beta_i v3)), q_i = G_i p */
        double nR_d[9]; /* n.(dR_k s) = (dR_kᵀ n).s */
        for (int k = 0; k < 3; k++) vm(3, 3, n_if, dR + 9 * k, 3, nR_d + 3 * k);
        for (int64_t i = 0; i < np + 1; i++) {
            double Ds[6], Gv[6], qi[6], bi, val[6];
            const double *Gi;
            if (i < np) {
                if (dsig[i] == 0.0) continue;
                Gi = ma->Gflat + 36 * i;
                const double *pi = pts + 3 * i;
                for (int j = 0; j < 3; j++) {
                    Ds[j] = dsig[i] * n_if[j];
                    Ds[3 + j] = dsig[i] * (nR_d[3 * j] * pi[0] + nR_d[3 * j + 1] * pi[1]
                                           + nR_d[3 * j + 2] * pi[2]);
                }
            } else {
                if (dsh == 0.0) continue;
                Gi = ma->Whead;
                for (int j = 0; j < 6; j++) Ds[j] = Jsh[j];
            }
            mv(6, 6, Gi, 6, v, Gv);
            twist_weights(Gi, pt, qi, &bi);
            double qv = 0.0;
            for (int a = 0; a < 6; a++) qv += qi[a] * v[a];
            for (int a = 0; a < 6; a++) val[a] = (er - eta1) * Gv[a] + (es - er) * qi[a] * v[3];
            val[3] += (es - er) * (qv - bi * v[3]);
            for (int a = 0; a < 6; a++)
                for (int c = 0; c < 6; c++) DMv[a * NZ + c] += val[a] * Ds[c];
        }
    }
    double Jv[6 * NZ], JU[3 * NZ];
    for (int p = 0; p < 6 * NZ; p++) Jf6[p] = Jf6[p] - DMv[p];
    mm(6, 6, NZ, Minv, 6, Jf6, NZ, Jv);
    if (iterate && der != 0.0) {
        /* the spin rate's own dependence: dv = d0 - wv der dv3, dv3 = d0_3 / (1 + der wv_3) */
        mv(6, 6, Minv, 6, Nv, wv);
        double den = 1.0 + der * wv[3];
        if (!(fabs(den) > 1e-12)) return HP_ERR_GEL;
        for (int c = 0; c < NZ; c++) {
            double dv3 = Jv[3 * NZ + c] / den;
            for (int a = 0; a < 6; a++) Jv[a * NZ + c] -= wv[a] * der * dv3;
        }
    }
    mm(3, 3, NZ, R, 3, Jv, NZ, JU);
    for (int k = 0; k < 3; k++) {
        double c1[3];
        mv(3, 3, dR + 9 * k, 3, Ub, c1);
        for (int i = 0; i < 3; i++) JU[i * NZ + 3 + k] += c1[i];
    }
    memcpy(J, JU, sizeof JU);
    double Ew[9] = {1.0, sa * tb, ca * tb, 0.0, ca, -sa, 0.0, sa / cb, ca / cb};
    mm(3, 3, NZ, Ew, 3, Jv + 3 * NZ, NZ, J + 3 * NZ);
    double dtt_da = wb[1] * ca - wb[2] * sa;
    J[3 * NZ + 3] += dtt_da * tb;
    J[3 * NZ + 4] += tt / (cb * cb);
    J[4 * NZ + 3] += -wb[1] * sa - wb[2] * ca;
    J[5 * NZ + 3] += dtt_da / cb;
    J[5 * NZ + 4] += tt * tb / cb;
    return HP_OK;
}

int hp_rhs(const hp_model *ma, const double *x, const double *pm, const double *M,
           const double *Om, int want_jac, int want_aux, double *g, double *J, double *aux)
{
    if (!ma || ma->n_pts < 1) return HP_ERR_ARGS;
    double *work = malloc(sizeof(double) * (size_t)(2 * ma->n_pts));
    if (!work) return HP_ERR_NOMEM;
    int st = rhs_impl(ma, x, pm, M, Om, want_jac, want_aux, g, J, aux, work);
    free(work);
    return st;
}

/* ------------------------------------------------------------------ the magnet and RK4 */

/* |phi|, [phi]x and [phi]x^2: what exp and the left Jacobian of SO(3) are built from. */
static double so3_parts(const double *phi, double *K, double *KK)
{
    skew(phi, K);
    mm(3, 3, 3, K, 3, K, 3, KK);
    return sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2]);
}

/* exp([phi]x) = I + sin(th)/th K + (1 - cos(th))/th^2 K^2 (series below 1e-8). */
void hp_rodrigues(const double *phi, double *out)
{
    double K[9], KK[9];
    double th = so3_parts(phi, K, KK);
    for (int p = 0; p < 9; p++) {
        double I = (p % 4 == 0) ? 1.0 : 0.0;
        if (th < 1e-8)
            out[p] = I + K[p] + 0.5 * KK[p];
        else
            out[p] = I + sin(th) / th * K[p] + (1.0 - cos(th)) / (th * th) * KK[p];
    }
}

/* J_l(phi) = I + (1 - cos(th))/th^2 K + (th - sin(th))/th^3 K^2 (series below 1e-5). */
void hp_left_jacobian(const double *phi, double *out)
{
    double K[9], KK[9];
    double th = so3_parts(phi, K, KK);
    for (int p = 0; p < 9; p++) {
        double I = (p % 4 == 0) ? 1.0 : 0.0;
        if (th < 1e-5)
            out[p] = I + 0.5 * K[p] + KK[p] / 6.0;
        else
            out[p] = I + (1.0 - cos(th)) / (th * th) * K[p] + (th - sin(th)) / (th * th * th) * KK[p];
    }
}

/* The magnet after tau s of uniform motion and spin: p_m, M, and with want_d the nq columns of
 * d(p_m, M, Omega) (e.g. d/d(f, p, moment), then one per tangent direction) into dU (9 x nq):
 * dM = Rot dM0 - tau [M]x J_l(tau Omega) dOm.  Every column is computed alone, so a column's
 * values do not depend on how many others there are. */
static void magnet_at(double tau, const double *pos, const double *vel, const double *M0,
                      const double *Om, const double *dpos, const double *dvel, const double *dM0,
                      const double *dOm, int nq, int want_d, double *pm, double *M, double *dU)
{
    double phi[3], Rot[9];
    for (int i = 0; i < 3; i++) phi[i] = Om[i] * tau;
    hp_rodrigues(phi, Rot);
    mv(3, 3, Rot, 3, M0, M);
    for (int i = 0; i < 3; i++) pm[i] = pos[i] + vel[i] * tau;
    if (!want_d) return;
    int w = 3 * nq;
    for (int p = 0; p < w; p++) dU[p] = dpos[p] + tau * dvel[p];
    double dMt[3 * HP_MAX_NQ];
    mm(3, 3, nq, Rot, 3, dM0, nq, dMt);
    if (tau != 0.0) {
        double SM[9], Jl[9], T[9], T2[3 * HP_MAX_NQ];
        skew(M, SM);
        hp_left_jacobian(phi, Jl);
        mm(3, 3, 3, SM, 3, Jl, 3, T);
        mm(3, 3, nq, T, 3, dOm, nq, T2);
        for (int p = 0; p < w; p++) dMt[p] = dMt[p] - tau * T2[p];
    }
    memcpy(dU + w, dMt, sizeof(double) * (size_t)w);
    memcpy(dU + 2 * w, dOm, sizeof(double) * (size_t)w);
}

/* gx = g(x), gS = A S + B (S: 6 x k). */
static int aug(const hp_model *ma, const double *x, const double *S, int64_t k, const double *pm,
               const double *M, const double *Om, const double *dU, int nq, const hp_sens *sens,
               double *gx, double *gS, double *J, double *work)
{
    int want = k > 0;
    int st = rhs_impl(ma, x, pm, M, Om, want, 0, gx, J, NULL, work);
    if (st != HP_OK || !want) return st;
    mm(6, 6, (int)k, J, NZ, S, (int)k, gS);
    if (sens->n_act > 0) {
        double Ju[6 * HP_MAX_NQ];
        mm(6, 9, nq, J + 6, NZ, dU, nq, Ju);
        for (int64_t i = 0; i < sens->n_act; i++)
            for (int r = 0; r < 6; r++) gS[r * k + sens->act_col[i]] += Ju[r * nq + sens->act_q[i]];
    }
    for (int64_t i = 0; i < sens->n_pl; i++)
        for (int r = 0; r < 6; r++) gS[r * k + sens->pl_col[i]] += J[r * NZ + sens->pl_zcol[i]];
    return HP_OK;
}

int hp_advance(const hp_model *ma, double *x, double *S, int64_t k, int64_t n, double dt,
               const double *pos, const double *vel, const double *M0, const double *Om,
               int64_t nq, const double *dpos, const double *dvel, const double *dM0,
               const double *dOm, const hp_sens *sens, int64_t *done)
{
    *done = 0;
    if (!ma || ma->n_pts < 1 || k < 0 || n < 0 || nq < 0 || nq > HP_MAX_NQ) return HP_ERR_ARGS;
    for (int64_t i = 0; i < sens->n_act; i++)
        if (sens->act_q[i] < 0 || sens->act_q[i] >= nq || sens->act_col[i] < 0 || sens->act_col[i] >= k)
            return HP_ERR_ARGS;
    for (int64_t i = 0; i < sens->n_pl; i++)
        if (sens->pl_zcol[i] < 0 || sens->pl_zcol[i] >= NZ || sens->pl_col[i] < 0 || sens->pl_col[i] >= k)
            return HP_ERR_ARGS;
    int want_d = sens->n_act > 0;
    int q = (int)nq;
    size_t ks = (size_t)(6 * k);
    double *buf = malloc(sizeof(double) * (2 * (size_t)ma->n_pts + 6 * ks + 1));
    if (!buf) return HP_ERR_NOMEM;
    double *work = buf, *k1s = buf + 2 * ma->n_pts, *k2s = k1s + ks, *k3s = k2s + ks,
           *k4s = k3s + ks, *Ss = k4s + ks;
    double J[6 * NZ], pm0[3], M_0[3], dU0[9 * HP_MAX_NQ] = {0}, pmh[3], M_h[3], dUh[9 * HP_MAX_NQ] = {0};
    double pm1[3], M_1[3], dU1[9 * HP_MAX_NQ] = {0}, k1x[6], k2x[6], k3x[6], k4x[6], xs[6];
    int st = HP_OK;
    magnet_at(0.0, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pm1, M_1, dU1);
    for (int64_t step = 0; step < n; step++) {
        double t0 = step * dt;
        memcpy(pm0, pm1, sizeof pm0);
        memcpy(M_0, M_1, sizeof M_0);
        memcpy(dU0, dU1, sizeof dU0);
        magnet_at(t0 + 0.5 * dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pmh, M_h, dUh);
        magnet_at(t0 + dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pm1, M_1, dU1);
        st = aug(ma, x, S, k, pm0, M_0, Om, dU0, q, sens, k1x, k1s, J, work);
        if (st != HP_OK) break;
        for (int i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * dt * k1x[i];
        for (size_t p = 0; p < ks; p++) Ss[p] = S[p] + 0.5 * dt * k1s[p];
        st = aug(ma, xs, Ss, k, pmh, M_h, Om, dUh, q, sens, k2x, k2s, J, work);
        if (st != HP_OK) break;
        for (int i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * dt * k2x[i];
        for (size_t p = 0; p < ks; p++) Ss[p] = S[p] + 0.5 * dt * k2s[p];
        st = aug(ma, xs, Ss, k, pmh, M_h, Om, dUh, q, sens, k3x, k3s, J, work);
        if (st != HP_OK) break;
        for (int i = 0; i < 6; i++) xs[i] = x[i] + dt * k3x[i];
        for (size_t p = 0; p < ks; p++) Ss[p] = S[p] + dt * k3s[p];
        st = aug(ma, xs, Ss, k, pm1, M_1, Om, dU1, q, sens, k4x, k4s, J, work);
        if (st != HP_OK) break;
        for (int i = 0; i < 6; i++) x[i] += dt / 6.0 * (k1x[i] + 2.0 * k2x[i] + 2.0 * k3x[i] + k4x[i]);
        for (size_t p = 0; p < ks; p++) S[p] += dt / 6.0 * (k1s[p] + 2.0 * k2s[p] + 2.0 * k3s[p] + k4s[p]);
        int finite = 1;
        for (int i = 0; i < 6; i++) finite &= isfinite(x[i]) ? 1 : 0;
        if (!finite) { st = HP_ERR_NONFINITE; break; }
        *done = step + 1;
    }
    free(buf);
    return st;
}

/* ------------------------------------------------------------------ error-controlled step */

#define HP_REJECT (-1) /* internal: the attempt failed its error test, refine */
#define HP_SAFETY 0.5  /* the refined substeps aim at this scaled error */

double hp_body_distance(const double *p, const double *c, const double *axis, double radius,
                        double height)
{
    double d[3] = {p[0] - c[0], p[1] - c[1], p[2] - c[2]};
    double dd = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    double na = axis ? sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]) : 0.0;
    if (!(na > 0.0)) return dd - sqrt(radius * radius + 0.25 * height * height);
    double a = (d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2]) / na, rr = 0.0;
    for (int i = 0; i < 3; i++) {
        double q = d[i] - a * axis[i] / na;
        rr += q * q;
    }
    double da = fabs(a) - 0.5 * height, dr = sqrt(rr) - radius;
    if (da <= 0.0 && dr <= 0.0) return da > dr ? da : dr; /* inside: minus the depth */
    double pa = da > 0.0 ? da : 0.0, pr_ = dr > 0.0 ? dr : 0.0;
    return sqrt(pa * pa + pr_ * pr_);
}

/* The magnet body at substep time tau for state x: its centre (absolute) and whether it is a
 * body at all. */
typedef struct {
    const hp_step_opts *o;
    const double *pos, *vel, *Om;
    int body;
    double reach; /* largest distance of a head or tail point from the CoM [m] */
} body_ctx;

static void magnet_centre(const hp_model *ma, const body_ctx *b, const double *x, double tau,
                          double *c)
{
    for (int i = 0; i < 3; i++) {
        c[i] = b->pos[i] + b->vel[i] * tau;
        if (ma->flags[HP_FL_POSMODE] == 1) c[i] += x[i];
    }
}

/* Signed distance of the head centre from the body's surface, and (if want_contact) the
 * contact test of the head sphere and the tail points (1 head, 2 tail, 0 none). */
static double head_clearance(const hp_model *ma, const body_ctx *b, const double *x, double tau,
                             int want_contact, int *contact)
{
    double R[9], hl[3], c[3], p[3];
    const hp_step_opts *o0 = b->o;
    magnet_centre(ma, b, x, tau, c);
    /* every point of the robot lies within reach of the CoM: a CoM farther than reach plus the
     * head's and the filament's radius from the body cannot touch it (the usual case: one
     * distance instead of the head's and every tail point's) */
    double pad = o0->head_radius > o0->tail_radius ? o0->head_radius : o0->tail_radius;
    double dcom = hp_body_distance(x, c, b->Om, o0->magnet_radius, o0->magnet_height);
    if (dcom > b->reach + pad) {
        if (want_contact) *contact = 0;
        return dcom - b->reach; /* a lower bound of the head's clearance: > 0 is all a caller asks */
    }
    hp_rotation(x[3], x[4], x[5], 0, R, NULL);
    mv(3, 3, R, 3, ma->head, hl);
    for (int i = 0; i < 3; i++) p[i] = x[i] + hl[i];
    const hp_step_opts *o = b->o;
    double dh = hp_body_distance(p, c, b->Om, o->magnet_radius, o->magnet_height);
    if (!want_contact) return dh;
    *contact = 0;
    if (dh <= o->head_radius) { *contact = 1; return dh; }
    for (int64_t j = 0; j < ma->n_pts; j++) {
        mv(3, 3, R, 3, ma->points + 3 * j, hl);
        for (int i = 0; i < 3; i++) p[i] = x[i] + hl[i];
        if (hp_body_distance(p, c, b->Om, o->magnet_radius, o->magnet_height) <= o->tail_radius) {
            *contact = 2;
            break;
        }
    }
    return dh;
}

static int all_finite(const double *v, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(v[i])) return 0;
    return 1;
}

typedef struct {
    double *work, *k1s, *k2s, *k3s, *k4s, *Ss;
} step_buf;

/* One state-only RK4 step of dt from x (k1 = g(x) given), the magnet at (pmh, Mh) at the middle
 * and (pm1, M1) at the end: the coarse step of the step-doubling check.  Any failure of the
 * right-hand side, a non-finite value or a stage inside the magnet's body is HP_REJECT: the
 * check's own stages jumped, so the substeps are too long. */
static int coarse_step(const hp_model *ma, const double *x, const double *k1, double dt,
                       const double *pmh, const double *Mh, const double *pm1, const double *M1,
                       const double *Om, const body_ctx *b, double th, double t1, double *work,
                       hp_step_info *info, double *out)
{
    double xs[6], k2[6], k3[6], k4[6], J[6 * NZ];
    const double *kin[3] = {k1, k2, k3};
    double *kout[3] = {k2, k3, k4};
    for (int s = 0; s < 3; s++) {
        double c = s < 2 ? 0.5 * dt : dt;
        for (int i = 0; i < 6; i++) xs[i] = x[i] + c * kin[s][i];
        if (!all_finite(xs, 6)) return HP_REJECT;
        if (b->body && !(head_clearance(ma, b, xs, s < 2 ? th : t1, 0, NULL) > 0.0)) return HP_REJECT;
        int st = rhs_impl(ma, xs, s < 2 ? pmh : pm1, s < 2 ? Mh : M1, Om, 0, 0, kout[s], J, NULL, work);
        info->n_rhs++;
        if (st != HP_OK) return HP_REJECT;
    }
    for (int i = 0; i < 6; i++) out[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    return all_finite(out, 6) ? HP_OK : HP_REJECT;
}

/* The larger of the scaled errors of e (6) against the state's tolerances, into *err. */
static void scaled_error(const hp_step_opts *o, const double *e, const double *xa, const double *xb,
                         double *err)
{
    for (int i = 0; i < 6; i++) {
        double sc = (i < 3 ? o->atol_pos : o->atol_ang) + o->rtol * fmax(fabs(xa[i]), fabs(xb[i]));
        double r = fabs(e[i]) / sc;
        if (!(r <= *err)) *err = r; /* NaN propagates */
    }
}

/* One attempt: n substeps of dt of [x, S] in place.  HP_OK (info->contact set if it stopped at
 * a contact), HP_REJECT (a substep's scaled error > 1, a non-finite value or a stage inside the
 * body; info->advanced = that substep's start, info->err its error) or a kernel error. */
static int attempt(const hp_model *ma, double *x, double *S, int64_t k, int64_t n, double dt,
                   const double *M0, int64_t nq, const double *dpos, const double *dvel,
                   const double *dM0, const double *dOm, const hp_sens *sens, const body_ctx *b,
                   const step_buf *w, hp_step_info *info)
{
    const hp_step_opts *o = b->o;
    const double *pos = b->pos, *vel = b->vel, *Om = b->Om;
    int want_d = sens->n_act > 0, q = (int)nq;
    size_t ks = (size_t)(6 * k);
    double J[6 * NZ], pm0[3], M_0[3], dU0[9 * HP_MAX_NQ] = {0}, pmh[3], M_h[3], dUh[9 * HP_MAX_NQ] = {0};
    double pm1[3], M_1[3], dU1[9 * HP_MAX_NQ] = {0}, k1x[6], k2x[6], k3x[6], k4x[6], k5x[6], xs[6], xn[6];
    int st;
    double xp[6], k1p[6], pmp_h[3], Mp_h[3], xc[6], e[6];
    info->err = 0.0;
    magnet_at(0.0, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pm1, M_1, dU1);
    st = aug(ma, x, S, k, pm1, M_1, Om, dU1, q, sens, k1x, w->k1s, J, w->work);
    info->n_rhs++;
    if (st != HP_OK) return st;
    for (int64_t step = 0; step < n; step++) {
        double t0 = step * dt;
        info->advanced = t0;
        if (step % 2 == 0) { memcpy(xp, x, sizeof xp); memcpy(k1p, k1x, sizeof k1p); }
        memcpy(pm0, pm1, sizeof pm0);
        memcpy(M_0, M_1, sizeof M_0);
        memcpy(dU0, dU1, sizeof dU0);
        magnet_at(t0 + 0.5 * dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pmh, M_h, dUh);
        magnet_at(t0 + dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, want_d, pm1, M_1, dU1);
        if (step % 2 == 0) { memcpy(pmp_h, pm1, sizeof pmp_h); memcpy(Mp_h, M_1, sizeof Mp_h); }
        const double *kx[3] = {k1x, k2x, k3x};
        double *ko[3] = {k2x, k3x, k4x}, *kso[3] = {w->k2s, w->k3s, w->k4s};
        const double *ksi[3] = {w->k1s, w->k2s, w->k3s};
        for (int s = 0; s < 3; s++) {
            double c = s < 2 ? 0.5 * dt : dt, ts = s < 2 ? t0 + 0.5 * dt : t0 + dt;
            for (int i = 0; i < 6; i++) xs[i] = x[i] + c * kx[s][i];
            for (size_t p = 0; p < ks; p++) w->Ss[p] = S[p] + c * ksi[s][p];
            if (!all_finite(xs, 6)) { info->err = INFINITY; return HP_REJECT; }
            if (b->body && !(head_clearance(ma, b, xs, ts, 0, NULL) > 0.0)) {
                info->err = INFINITY; /* the field would be evaluated inside the body */
                return HP_REJECT;
            }
            st = aug(ma, xs, w->Ss, k, s < 2 ? pmh : pm1, s < 2 ? M_h : M_1, Om, s < 2 ? dUh : dU1,
                     q, sens, ko[s], kso[s], J, w->work);
            info->n_rhs++;
            if (st != HP_OK) return st;
        }
        for (int i = 0; i < 6; i++) xn[i] = x[i] + dt / 6.0 * (k1x[i] + 2.0 * k2x[i] + 2.0 * k3x[i] + k4x[i]);
        if (!all_finite(xn, 6)) { info->err = INFINITY; return HP_REJECT; }
        if (b->body && !(head_clearance(ma, b, xn, t0 + dt, 0, NULL) > 0.0)) {
            info->err = INFINITY;
            return HP_REJECT;
        }
        for (size_t p = 0; p < ks; p++)
            S[p] += dt / 6.0 * (w->k1s[p] + 2.0 * w->k2s[p] + 2.0 * w->k3s[p] + w->k4s[p]);
        /* k5 = g(x_new): the next substep's k1 (FSAL), with the tangents' part if there is one */
        int last = step + 1 == n;
        if (last)
            st = rhs_impl(ma, xn, pm1, M_1, Om, 0, 0, k5x, J, NULL, w->work);
        else
            st = aug(ma, xn, S, k, pm1, M_1, Om, dU1, q, sens, k5x, w->k1s, J, w->work);
        info->n_rhs++;
        if (st != HP_OK) return st;
        for (int i = 0; i < 6; i++) e[i] = dt / 6.0 * (k4x[i] - k5x[i]);
        scaled_error(o, e, x, xn, &info->err);
        /* step doubling, the check that does not trust the stages: every pair of substeps
         * against one coarse step of 2 dt from the pair's start (Richardson: the pair's error is
         * (pair - coarse) / 15), an unpaired last substep against itself as two halves.  The
         * FSAL companion alone misses a step whose stages all jumped far from the magnet (each
         * stage then sees a weak field and k4 ~ k5); the coarse step jumps elsewhere. */
        if (step % 2 == 1) {
            if (coarse_step(ma, xp, k1p, 2.0 * dt, pmp_h, Mp_h, pm1, M_1, Om, b, t0, t0 + dt, w->work,
                            info, xc) != HP_OK) { info->err = INFINITY; return HP_REJECT; }
            for (int i = 0; i < 6; i++) e[i] = (xn[i] - xc[i]) / 15.0;
            scaled_error(o, e, xp, xn, &info->err);
        } else if (last) {
            double pq[3], Mq[3], dUq[9 * HP_MAX_NQ], xh[6], kh[6], J2[6 * NZ];
            magnet_at(t0 + 0.25 * dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, 0, pq, Mq, dUq);
            int ok = coarse_step(ma, x, k1x, 0.5 * dt, pq, Mq, pmh, M_h, Om, b, t0 + 0.25 * dt,
                                 t0 + 0.5 * dt, w->work, info, xh) == HP_OK;
            if (ok) {
                ok = rhs_impl(ma, xh, pmh, M_h, Om, 0, 0, kh, J2, NULL, w->work) == HP_OK;
                info->n_rhs++;
            }
            if (ok) {
                magnet_at(t0 + 0.75 * dt, pos, vel, M0, Om, dpos, dvel, dM0, dOm, q, 0, pq, Mq, dUq);
                ok = coarse_step(ma, xh, kh, 0.5 * dt, pq, Mq, pm1, M_1, Om, b, t0 + 0.75 * dt, t0 + dt,
                                 w->work, info, xc) == HP_OK;
            }
            if (!ok) { info->err = INFINITY; return HP_REJECT; }
            for (int i = 0; i < 6; i++) e[i] = (xc[i] - xn[i]) * (16.0 / 15.0);
            scaled_error(o, e, x, xn, &info->err);
        }
        if (!(info->err <= 1.0)) return HP_REJECT;
        memcpy(x, xn, sizeof xn);
        memcpy(k1x, k5x, sizeof k5x);
        info->substeps = step + 1;
        info->advanced = t0 + dt;
        if (b->body) {
            int contact = 0;
            head_clearance(ma, b, x, t0 + dt, 1, &contact);
            if (contact) { info->contact = contact; return HP_OK; }
        }
    }
    return HP_OK;
}

static void head_distance(const hp_model *ma, const body_ctx *b, const double *x, double tau,
                          hp_step_info *info)
{
    double R[9], hl[3], c[3], dd = 0.0;
    hp_rotation(x[3], x[4], x[5], 0, R, NULL);
    mv(3, 3, R, 3, ma->head, hl);
    magnet_centre(ma, b, x, tau, c);
    for (int i = 0; i < 3; i++) dd += (x[i] + hl[i] - c[i]) * (x[i] + hl[i] - c[i]);
    info->distance = sqrt(dd);
}

int hp_step(const hp_model *ma, double *x, double *S, int64_t k, double h, const double *pos,
            const double *vel, const double *M0, const double *Om, int64_t nq, const double *dpos,
            const double *dvel, const double *dM0, const double *dOm, const hp_sens *sens,
            const hp_step_opts *o, hp_step_info *info)
{
    memset(info, 0, sizeof *info);
    if (!ma || !o || ma->n_pts < 1 || k < 0 || nq < 0 || nq > HP_MAX_NQ || !(h > 0.0) ||
        !(o->max_step > 0.0) || o->max_substeps < 1 || !(o->rtol >= 0.0) || !(o->atol_pos >= 0.0) ||
        !(o->atol_ang >= 0.0) || !(o->rtol + o->atol_pos > 0.0) || !(o->rtol + o->atol_ang > 0.0) ||
        !(o->magnet_radius >= 0.0) || !(o->magnet_height >= 0.0) || !(o->head_radius >= 0.0) ||
        !(o->tail_radius >= 0.0))
        return HP_ERR_ARGS;
    for (int64_t i = 0; i < sens->n_act; i++)
        if (sens->act_q[i] < 0 || sens->act_q[i] >= nq || sens->act_col[i] < 0 || sens->act_col[i] >= k)
            return HP_ERR_ARGS;
    for (int64_t i = 0; i < sens->n_pl; i++)
        if (sens->pl_zcol[i] < 0 || sens->pl_zcol[i] >= NZ || sens->pl_col[i] < 0 || sens->pl_col[i] >= k)
            return HP_ERR_ARGS;
    double ratio = h / o->max_step;
    int64_t n = ratio - 1e-9 >= (double)o->max_substeps ? o->max_substeps + 1
                                                        : (int64_t)ceil(ratio - 1e-9);
    if (n < 1) n = 1;
    if (n > o->max_substeps) return HP_ERR_ARGS; /* max_step too small for h: a parameter error */
    size_t ks = (size_t)(6 * k);
    double *buf = malloc(sizeof(double) * (2 * (size_t)ma->n_pts + 6 * ks + 1));
    if (!buf) return HP_ERR_NOMEM;
    step_buf w = {buf, buf + 2 * ma->n_pts, 0, 0, 0, 0};
    w.k2s = w.k1s + ks; w.k3s = w.k2s + ks; w.k4s = w.k3s + ks; w.Ss = w.k4s + ks;
    double *S0 = w.Ss + ks, x0[6];
    memcpy(x0, x, sizeof x0);
    if (ks) memcpy(S0, S, sizeof(double) * ks);
    body_ctx b = {o, pos, vel, Om, o->magnet_radius > 0.0 || o->magnet_height > 0.0, 0.0};
    for (int64_t j = 0; j <= ma->n_pts; j++) {
        const double *q = j < ma->n_pts ? ma->points + 3 * j : ma->head;
        double r = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        if (r > b.reach) b.reach = r;
    }
    int st;
    if (b.body) { /* touching at the step start (e.g. a magnet moved onto the robot): no step */
        int contact = 0;
        head_clearance(ma, &b, x, 0.0, 1, &contact);
        if (contact) {
            info->contact = contact;
            head_distance(ma, &b, x, 0.0, info);
            free(buf);
            return HP_OK;
        }
    }
    for (;;) {
        st = attempt(ma, x, S, k, n, h / (double)n, M0, nq, dpos, dvel, dM0, dOm, sens, &b, &w, info);
        if (st != HP_REJECT) break;
        info->rejected++;
        double err = info->err;
        /* the 4th-root rule (the estimate is O(dt^4) per substep), at least doubling */
        double want = isfinite(err) ? (double)n * pow(err / HP_SAFETY, 0.25) : 0.0;
        int64_t m = 2 * n;
        if (want > (double)m) m = want >= (double)o->max_substeps ? o->max_substeps + 1 : (int64_t)ceil(want);
        if (n >= o->max_substeps) { st = HP_ERR_TOLERANCE; break; }
        if (m > o->max_substeps) m = o->max_substeps;
        memcpy(x, x0, sizeof x0);
        if (ks) memcpy(S, S0, sizeof(double) * ks);
        n = m;
    }
    if (st == HP_OK) {
        head_distance(ma, &b, x, info->advanced, info);
    } else {
        /* failed: x is the state at the start of the failing substep (info->advanced into the
         * step): its distance is reported, then the state goes back to the step start */
        if (st == HP_ERR_TOLERANCE) info->substeps = n;
        head_distance(ma, &b, x, info->advanced, info);
        memcpy(x, x0, sizeof x0);
        if (ks) memcpy(S, S0, sizeof(double) * ks);
    }
    free(buf);
    return st;
}

double hp_reynolds(const hp_model *ma, const double *U, double head_sigma, double length)
{
    const double *theta = ma->theta, *pr = ma->pr;
    double eta2 = ma->flags[HP_FL_GEL] != 0 ? theta[2] : theta[1];
    double eta = theta[0] + (eta2 - theta[0]) * head_sigma;
    double rho = pr[HP_PR_RHO1] + (pr[HP_PR_RHO2] - pr[HP_PR_RHO1]) * head_sigma;
    double speed = sqrt(U[0] * U[0] + U[1] * U[1] + U[2] * U[2]);
    return speed * length * rho / eta;
}

int hp_stalled(const double *x_before, const double *x_after, const double *M)
{
    if (M[0] == 0.0 && M[1] == 0.0 && M[2] == 0.0) return 0;
    for (int i = 0; i < 6; i++)
        if (memcmp(&x_before[i], &x_after[i], sizeof(double)) != 0) return 0;
    return 1;
}
