/* plant_setup.c: the native plant's parameters: their checks (the pythonfmu plant's messages,
 * HelixPlant.check_parameters / PlantParams.problems / HelixGeometry.problems) and what is built
 * from them (helixplant.geometry.discretise, helixplant.drag, helixplant.model.PlantModel), so
 * that the kernel's hp_model holds the same numbers as the Python plant's. SI units throughout. */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "instance.h"

#define PI 3.14159265358979323846
#define R(name) (I->st.r[VR_##name])
#define INT(name) (I->st.i[VR_##name])

static const char *TAN_SEEDS[5] = {"eta1", "eta2", "eta_gel", "E_gel", "m_head"};

typedef struct { char *buf; size_t n; int count; } problems;

static void add(problems *p, const char *fmt, ...)
{
    size_t len = strlen(p->buf);
    va_list ap;
    if (p->count++ && len + 2 < p->n) {
        strcat(p->buf, "; ");
        len += 2;
    }
    va_start(ap, fmt);
    if (len < p->n) vsnprintf(p->buf + len, p->n - len, fmt, ap);
    va_end(ap);
}

static void positive(problems *p, const char *name, double v)
{
    char b[32];
    if (!(isfinite(v) && v > 0)) add(p, "%s = %s must be a positive finite number", name, py_repr(v, b));
}

static void geometry_problems(Instance *I, problems *p)
{
    char b1[32], b2[32];
    int before = p->count;
    positive(p, "length", R(length));
    positive(p, "pitch", R(pitch));
    positive(p, "helix_radius", R(helix_radius));
    positive(p, "filament_radius", R(filament_radius));
    positive(p, "head_radius", R(head_radius));
    positive(p, "rho_head", R(rho_head));
    positive(p, "rho_tail", R(rho_tail));
    if (INT(handedness) != 1 && INT(handedness) != -1)
        add(p, "handedness = %d must be +1 or -1", (int)INT(handedness));
    if (!isfinite(R(head_position)))
        add(p, "head_position = %s must be finite", py_repr(R(head_position), b1));
    if (p->count == before && R(filament_radius) >= R(helix_radius))
        add(p, "filament_radius = %s must be smaller than helix_radius = %s",
            py_repr(R(filament_radius), b1), py_repr(R(helix_radius), b2));
    if (p->count == before && R(pitch) < 2 * R(filament_radius))
        add(p, "pitch = %s must be at least 2 filament_radius = %s (adjacent turns would "
            "interpenetrate)", py_repr(R(pitch), b1), py_repr(2 * R(filament_radius), b2));
}

static int is_real_parameter(const char *name)
{
    for (int vr = 0; vr < HV_NV; vr++)
        if (HV_VARS[vr].type == HV_REAL && HV_VARS[vr].causality == HV_PARAMETER &&
            strcmp(HV_VARS[vr].name, name) == 0) return 1;
    return 0;
}

static void tangent_problems(Instance *I, problems *p)
{
    const char *allowed = "eta1, eta2, eta_gel, E_gel, m_head";
    for (int k = 0; k < HP_NTAN; k++) {
        const char *name = I->st.s[VR_tan0_param + k];
        int ok = name[0] == '\0';
        for (int j = 0; j < 5; j++) ok |= strcmp(name, TAN_SEEDS[j]) == 0;
        if (ok) continue;
        if (is_real_parameter(name))
            add(p, "tan%d_param = '%s' is a Real parameter of the HelixPlant that its tangents do "
                "not differentiate with respect to: expected empty or one of %s", k, name, allowed);
        else
            add(p, "tan%d_param = '%s' is not a Real parameter of the HelixPlant: expected empty "
                "or one of %s", k, name, allowed);
    }
}

int model_check(Instance *I, char *msg, size_t n)
{
    problems p = {msg, n, 0};
    char b1[32], b2[32], b3[32];
    msg[0] = '\0';
    if (INT(drag_model) != 0 && INT(drag_model) != 1)
        add(&p, "drag_model = %d must be 0 or 1", (int)INT(drag_model));
    if (INT(medium2_model) != 0 && INT(medium2_model) != 1)
        add(&p, "medium2_model = %d must be 0 or 1", (int)INT(medium2_model));
    if (INT(max_substeps) < 1) add(&p, "max_substeps = %d must be at least 1", (int)INT(max_substeps));
    geometry_problems(I, &p);
    positive(&p, "eta1", R(eta1));
    positive(&p, "eta2", R(eta2));
    positive(&p, "eta_gel", R(eta_gel));
    positive(&p, "m_head", R(m_head));
    positive(&p, "max_step", R(max_step));
    positive(&p, "rho1", R(rho1));
    positive(&p, "rho2", R(rho2));
    {
        const char *names[8] = {"E_gel", "g", "interface_width", "rtol", "atol", "atol_angle",
                                "magnet_radius", "magnet_height"};
        double vals[8] = {R(E_gel), R(g), R(interface_width), R(rtol), R(atol), R(atol_angle),
                          R(magnet_radius), R(magnet_height)};
        for (int j = 0; j < 8; j++)
            if (!(isfinite(vals[j]) && vals[j] >= 0))
                add(&p, "%s = %s must be a non-negative finite number", names[j], py_repr(vals[j], b1));
    }
    if (!(R(rtol) + R(atol) > 0 && R(rtol) + R(atol_angle) > 0))
        add(&p, "rtol = %s, atol = %s m, atol_angle = %s rad: a tolerance of zero for every component",
            py_repr(R(rtol), b1), py_repr(R(atol), b2), py_repr(R(atol_angle), b3));
    if (!(R(max_reynolds) > 0)) add(&p, "max_reynolds = %s must be positive", py_repr(R(max_reynolds), b1));
    {
        double r = R(magnet_radius), hr = R(magnet_height);
        if (isfinite(r) && isfinite(hr) && (r > 0) != (hr > 0))
            add(&p, "magnet_radius = %s m and magnet_height = %s m: both positive (a disk) or both 0 "
                "(a point magnet)", py_repr(r, b1), py_repr(hr, b2));
    }
    if (INT(drag_model) != 0 && INT(drag_model) != 1)
        add(&p, "drag_model = '<%d>' must be 'lighthill' or 'gray_hancock'", (int)INT(drag_model));
    if (INT(medium2_model) != 0 && INT(medium2_model) != 1)
        add(&p, "medium2_model = '<%d>' must be 'newtonian' or 'gel'", (int)INT(medium2_model));
    if (INT(n_segments) < 4 || INT(n_segments) > 100000)
        add(&p, "n_segments = %d must be an integer in [4, 100000]", (int)INT(n_segments));
    if (INT(position_mode) != 0 && INT(position_mode) != 1)
        add(&p, "position_mode = %d must be 0 (absolute) or 1 (offset)", (int)INT(position_mode));
    {
        double nx = R(interface_nx), ny = R(interface_ny), nz = R(interface_nz);
        if (!(isfinite(nx) && isfinite(ny) && isfinite(nz)) || sqrt(nx * nx + ny * ny + nz * nz) == 0)
            add(&p, "interface_normal = (%s, %s, %s) must be a non-zero 3-vector", py_repr(nx, b1),
                py_repr(ny, b2), py_repr(nz, b3));
        nx = R(interface_x), ny = R(interface_y), nz = R(interface_z);
        if (!(isfinite(nx) && isfinite(ny) && isfinite(nz)))
            add(&p, "interface_point = (%s, %s, %s) must be a finite 3-vector", py_repr(nx, b1),
                py_repr(ny, b2), py_repr(nz, b3));
    }
    for (int j = 0; j < 6; j++) {
        double v = I->st.r[VR_x0 + j];
        if (!isfinite(v)) add(&p, "%s = %s must be finite", HV_VARS[VR_x0 + j].name, py_repr(v, b1));
    }
    tangent_problems(I, &p);
    if (!p.count && fabs(cos(R(beta0))) < 1e-6)
        add(&p, "beta0 = %s is at the Euler-angle singularity", py_repr(R(beta0), b1));
    return p.count;
}

/* ------------------------------------------------------------------ what is built */
static void skew(const double v[3], double S[9])
{
    S[0] = 0.0;   S[1] = -v[2]; S[2] = v[1];
    S[3] = v[2];  S[4] = 0.0;   S[5] = -v[0];
    S[6] = -v[1]; S[7] = v[0];  S[8] = 0.0;
}

static void matmul3(const double *A, const double *B, double *C)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[3 * i + j] = A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j];
}

/* the inverse of the 6 x 6 matrix A (Gauss-Jordan, partial pivoting); 0 when singular */
static int inverse6(const double *A, double *out)
{
    double a[6][12];
    for (int i = 0; i < 6; i++)
        for (int j = 0; j < 12; j++) a[i][j] = j < 6 ? A[6 * i + j] : (j - 6 == i);
    for (int c = 0; c < 6; c++) {
        int piv = c;
        for (int r = c + 1; r < 6; r++) if (fabs(a[r][c]) > fabs(a[piv][c])) piv = r;
        if (a[piv][c] == 0.0) return 0;
        if (piv != c) for (int j = 0; j < 12; j++) { double t = a[c][j]; a[c][j] = a[piv][j]; a[piv][j] = t; }
        double d = a[c][c];
        for (int j = 0; j < 12; j++) a[c][j] /= d;
        for (int r = 0; r < 6; r++) {
            if (r == c || a[r][c] == 0.0) continue;
            double f = a[r][c];
            for (int j = 0; j < 12; j++) a[r][j] -= f * a[c][j];
        }
    }
    for (int i = 0; i < 6; i++) for (int j = 0; j < 6; j++) out[6 * i + j] = a[i][j + 6];
    return 1;
}

/* the segment matrices G_i (Eq. 6) per unit viscosity and the whole tail's W_tail */
static void segments(hp_static *M, const double *tang, int64_t N, double ds, double ct, double cn)
{
    memset(M->Wtail, 0, sizeof M->Wtail);
    for (int64_t i = 0; i < N; i++) {
        const double *t = tang + 3 * i;
        double K[9], S[9], KS[9], SK[9], SKS[9], *G = M->Gflat + 36 * i;
        for (int a = 0; a < 3; a++)
            for (int b = 0; b < 3; b++) {
                double tt = t[a] * t[b];
                K[3 * a + b] = ct * tt + cn * ((a == b) - tt);
            }
        skew(M->points + 3 * i, S);
        matmul3(K, S, KS);
        matmul3(S, K, SK);
        matmul3(S, KS, SKS);
        for (int a = 0; a < 3; a++)
            for (int b = 0; b < 3; b++) {
                G[6 * a + b] = K[3 * a + b] * ds;
                G[6 * a + b + 3] = -KS[3 * a + b] * ds;
                G[6 * (a + 3) + b] = SK[3 * a + b] * ds;
                G[6 * (a + 3) + b + 3] = -SKS[3 * a + b] * ds;
            }
        for (int j = 0; j < 36; j++) M->Wtail[j] += G[j];
    }
}

static void head_matrix(hp_static *M, double radius)
{
    /* as numpy evaluates -a * H @ H + d * I: ((-a) H) @ H */
    double a = 6 * PI * radius, d = 8 * PI * pow(radius, 3), H[9], aH[9], HH[9];
    skew(M->head, H);
    for (int j = 0; j < 9; j++) aH[j] = -a * H[j];
    matmul3(aH, H, HH);
    memset(M->Whead, 0, sizeof M->Whead);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            M->Whead[6 * i + j] = a * (i == j);
            M->Whead[6 * i + j + 3] = -a * H[3 * i + j];
            M->Whead[6 * (i + 3) + j] = a * H[3 * i + j];
            M->Whead[6 * (i + 3) + j + 3] = HH[3 * i + j] + d * (i == j);
        }
}

/* discretise (geometry.discretise): points (about the CoM), tangents, head, CoV, mass */
static int discretise(Instance *I, hp_static *M, double **tang_out, double *ds_out)
{
    int64_t N = INT(n_segments);
    double L = R(length), lam = R(pitch), Rh = R(helix_radius), a = R(filament_radius);
    double chi = INT(handedness), th = atan2(2 * PI * Rh, lam), ell = L / cos(th);
    double c = lam / (2 * PI), norm = hypot(c, Rh), dphi = 2 * PI * (L / lam) / N;
    double *tang = malloc(sizeof(double) * 3 * N), tc[3] = {0, 0, 0}, com[3], cov[3], hg[3];
    M->points = malloc(sizeof(double) * 3 * N);
    M->Gflat = malloc(sizeof(double) * 36 * N);
    if (!tang || !M->points || !M->Gflat) { free(tang); return 0; }
    for (int64_t i = 0; i < N; i++) {
        double phi = (i + 0.5) * dphi, cp = cos(phi), sp = sin(phi), *p = M->points + 3 * i;
        p[0] = c * phi; p[1] = Rh * cp; p[2] = chi * Rh * sp;
        tang[3 * i] = c / norm; tang[3 * i + 1] = -Rh * sp / norm; tang[3 * i + 2] = chi * Rh * cp / norm;
        for (int j = 0; j < 3; j++) tc[j] += p[j];
    }
    for (int j = 0; j < 3; j++) tc[j] /= (double)N;
    double v_tail = PI * pow(a, 2) * ell, rhr = R(head_radius);
    double v_head = 4.0 / 3.0 * PI * pow(rhr, 3);
    double m_tail = R(rho_tail) * v_tail, m_head = R(rho_head) * v_head;
    hg[0] = R(head_position); hg[1] = hg[2] = 0.0;
    for (int j = 0; j < 3; j++) {
        com[j] = (m_tail * tc[j] + m_head * hg[j]) / (m_tail + m_head);
        cov[j] = (v_tail * tc[j] + v_head * hg[j]) / (v_tail + v_head);
    }
    for (int64_t i = 0; i < N; i++) for (int j = 0; j < 3; j++) M->points[3 * i + j] -= com[j];
    for (int j = 0; j < 3; j++) { M->head[j] = hg[j] - com[j]; M->cov[j] = cov[j] - com[j]; }
    M->e_m[0] = 0.0; M->e_m[1] = 1.0; M->e_m[2] = 0.0;
    M->axis[0] = 0.0; M->axis[1] = -com[1]; M->axis[2] = -com[2];
    M->pr[HP_PR_MASS] = m_tail + m_head;
    M->pr[HP_PR_VOL] = v_tail + v_head;
    *tang_out = tang;
    *ds_out = ell / N;
    return 1;
}

static int coefficients(Instance *I, double *ct, double *cn, char *msg, size_t n)
{
    double a = R(filament_radius), lam = R(pitch), th = atan2(2 * PI * R(helix_radius), lam), lg;
    char b1[32], b2[32], b3[32];
    if (INT(drag_model) == 0) {
        lg = log(2 * (0.09 * lam / cos(th)) / a);
        *ct = 2 * PI * 1.0 / lg; *cn = 4 * PI * 1.0 / (lg + 0.5);
    } else {
        lg = log(2 * lam / a);
        *ct = 2 * PI * 1.0 / (lg - 0.5); *cn = 4 * PI * 1.0 / (lg + 0.5);
    }
    if (*ct > 0 && *cn > 0) return 1;
    snprintf(msg, n, "ValueError: drag coefficients C_t = %s, C_n = %s are not positive for this "
             "geometry (filament too thick for RFT: a = %s m)", py_repr(*ct, b1), py_repr(*cn, b2),
             py_repr(a, b3));
    return 0;
}

static void scalars(Instance *I, hp_static *M)
{
    double nv[3] = {R(interface_nx), R(interface_ny), R(interface_nz)};
    double q[3] = {R(interface_x), R(interface_y), R(interface_z)}, w = R(interface_width);
    double nn = sqrt(nv[0] * nv[0] + nv[1] * nv[1] + nv[2] * nv[2]), reach = 0.0;
    for (int j = 0; j < 3; j++) M->n_if[j] = nv[j] / nn;
    double cif = M->n_if[0] * q[0] + M->n_if[1] * q[1] + M->n_if[2] * q[2];
    M->gvec[0] = M->gvec[1] = 0.0;
    M->gvec[2] = I->st.i[VR_gravity] ? -R(g) : 0.0;
    for (int64_t i = 0; i < INT(n_segments); i++) {
        const double *p = M->points + 3 * i;
        double r = sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]);
        if (r > reach) reach = r;
    }
    double hr = sqrt(M->head[0] * M->head[0] + M->head[1] * M->head[1] + M->head[2] * M->head[2]);
    if (hr > reach) reach = hr;
    M->pr[HP_PR_WIDTH] = w;
    M->pr[HP_PR_C] = cif;
    M->pr[HP_PR_RHO1] = R(rho1);
    M->pr[HP_PR_RHO2] = R(rho2);
    M->pr[HP_PR_SAT] = w > 0 ? reach + 25.0 * w : reach;
    M->pr[HP_PR_MIND2] = pow(2 * R(head_radius), 2);
    M->pr[HP_PR_OMFLOOR] = 2 * PI * 0.1;
    M->theta[0] = R(eta1); M->theta[1] = R(eta2); M->theta[2] = R(eta_gel);
    M->theta[3] = R(E_gel); M->theta[4] = R(m_head);
    M->flags[HP_FL_POSMODE] = INT(position_mode);
    M->flags[HP_FL_FORCE] = I->st.i[VR_magnetic_force] != 0;
    M->flags[HP_FL_PRINTED] = I->st.i[VR_buoyancy_torque_printed] != 0;
    M->flags[HP_FL_GEL] = INT(medium2_model) == 1;
    M->flags[HP_FL_SATCACHE] = 0;  /* set once the cache is filled */
}

static void point_model(hp_static *M, int64_t N)
{
    hp_model *m = &M->m;
    m->theta = M->theta; m->flags = M->flags; m->pr = M->pr; m->points = M->points;
    m->Gflat = M->Gflat; m->Wtail = M->Wtail; m->Whead = M->Whead; m->head = M->head;
    m->cov = M->cov; m->e_m = M->e_m; m->axis = M->axis; m->n_if = M->n_if; m->gvec = M->gvec;
    m->Minv_sat = M->Minv_sat; m->n_pts = N;
}

int model_build(Instance *I, char *msg, size_t n)
{
    hp_static *M = &I->model;
    double ct, cn, *tang = NULL, ds;
    model_free(I);
    if (!coefficients(I, &ct, &cn, msg, n)) return ST_ERROR;
    if (!discretise(I, M, &tang, &ds)) {
        snprintf(msg, n, "MemoryError: no memory for %d segments", (int)INT(n_segments));
        model_free(I);
        return ST_ERROR;
    }
    segments(M, tang, INT(n_segments), ds, ct, cn);
    free(tang);
    head_matrix(M, R(head_radius));
    scalars(I, M);
    point_model(M, INT(n_segments));
    memset(M->Minv_sat, 0, sizeof M->Minv_sat);
    int gel = INT(medium2_model) == 1, sides = gel ? 1 : 2;
    for (int side = 0; side < sides; side++) {
        double x[6] = {0, 0, 0, 0, 0, 0}, Mb[36];
        for (int j = 0; j < 3; j++)
            x[j] = M->n_if[j] * (M->pr[HP_PR_C] + (side ? 1 : -1) * 2 * M->pr[HP_PR_SAT]);
        if (hp_resistance_body(&M->m, x, 0.0, Mb) != HP_OK || !inverse6(Mb, M->Minv_sat + 36 * side)) {
            snprintf(msg, n, "LinAlgError: the resistance matrix wholly in medium %d is singular", side + 1);
            model_free(I);
            return ST_ERROR;
        }
    }
    M->flags[HP_FL_SATCACHE] = gel ? 1 : 3;
    for (int k = 0; k < HP_NTAN; k++) {
        M->tan_seed[k] = -1;
        for (int j = 0; j < 5; j++)
            if (strcmp(I->st.s[VR_tan0_param + k], TAN_SEEDS[j]) == 0) M->tan_seed[k] = HP_ITH + j;
    }
    memcpy(M->params_r, I->st.r, sizeof M->params_r);
    memcpy(M->params_i, I->st.i, sizeof M->params_i);
    memcpy(M->params_s, I->st.s, sizeof M->params_s);
    M->built = 1;
    return ST_OK;
}

void model_free(Instance *I)
{
    free(I->model.points);
    free(I->model.Gflat);
    I->model.points = I->model.Gflat = NULL;
    I->model.built = 0;
}
