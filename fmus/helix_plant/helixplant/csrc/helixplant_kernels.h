/* helixplant_kernels.h: the plant's right-hand side g(x, u, lambda), its exact Jacobian
 * dg/dz, and the fixed-step RK4 of the augmented system [x, S] (C99, no dependencies
 * beyond libm).
 *
 * The only implementation of the plant's dynamics: the Python package binds it with ctypes
 * (helixplant/kernels.py), and it is the core of a plant FMU that needs no Python at all.
 *
 * Layout of z: x (0-5), p_m (6-8), M (9-11), Omega (12-14), theta (15-19) with
 * theta = (eta1, eta2, eta_gel, E_gel, m_head).  Every matrix is row-major double.
 * Units are SI throughout (m, rad, s, A m^2, T, N, Pa s, kg/m^3).
 */
#ifndef HELIXPLANT_KERNELS_H
#define HELIXPLANT_KERNELS_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define HP_NZ 20
#define HP_ITH 15
#define HP_N_PR 9
#define HP_N_FLAGS 5
#define HP_N_AUX 42
#define HP_ABI_VERSION 3
/* most magnet-derivative columns hp_advance takes (nq) */
#define HP_MAX_NQ 8

/* integer flags */
/* HP_FL_SATCACHE: bit k set = Minv_sat[k] holds the inverse resistance wholly in medium k + 1 */
enum { HP_FL_POSMODE, HP_FL_FORCE, HP_FL_PRINTED, HP_FL_GEL, HP_FL_SATCACHE };
/* scalar parameters */
enum { HP_PR_WIDTH, HP_PR_C, HP_PR_MASS, HP_PR_VOL, HP_PR_RHO1, HP_PR_RHO2, HP_PR_SAT,
       HP_PR_MIND2, HP_PR_OMFLOOR };
/* offsets in aux */
enum { HP_AUX_U = 0, HP_AUX_W = 3, HP_AUX_B = 6, HP_AUX_FM = 9, HP_AUX_TM = 12, HP_AUX_AXIS = 15,
       HP_AUX_TAIL = 18, HP_AUX_HEADSIG = 19, HP_AUX_DBDD = 20, HP_AUX_DBDM = 29,
       HP_AUX_HEADV = 38, HP_AUX_ETAR = 41 };
/* status codes */
enum { HP_OK = 0, HP_ERR_EULER = 1, HP_ERR_MAGNET = 2, HP_ERR_NONFINITE = 3,
       HP_ERR_SINGULAR = 4, HP_ERR_NOMEM = 5, HP_ERR_ARGS = 6, HP_ERR_GEL = 7 };

/* One parameter set of the plant (every pointer is borrowed; nothing is copied). */
typedef struct {
    const double *theta;    /* [5] plant parameters (eta1, eta2, eta_gel, E_gel, m_head) */
    const int64_t *flags;   /* [HP_N_FLAGS] */
    const double *pr;       /* [HP_N_PR] */
    const double *points;   /* [n_pts][3] segment midpoints, body frame about the CoM [m] */
    const double *Gflat;    /* [n_pts][36] per-segment 6x6 resistance per unit viscosity */
    const double *Wtail;    /* [36] the whole tail's resistance per unit viscosity */
    const double *Whead;    /* [36] the head's resistance per unit viscosity */
    const double *head;     /* [3] head centre, body frame [m] */
    const double *cov;      /* [3] centre of volume, body frame [m] */
    const double *e_m;      /* [3] direction of the head's moment, body frame */
    const double *axis;     /* [3] a point of the helix axis (direction e1), body frame [m] */
    const double *n_if;     /* [3] unit normal of the interface */
    const double *gvec;     /* [3] gravity [m/s^2] */
    const double *Minv_sat; /* [2][36] inverse resistance wholly in medium 1 / medium 2 */
    int64_t n_pts;
} hp_model;

/* The sensitivity columns: magnet-derivative column act_q[i] (0 <= act_q[i] < nq) feeds
 * column act_col[i] through dg/du dU; plant parameter z column pl_zcol[i] feeds column
 * pl_col[i] (a column may have both: the contributions add). */
typedef struct {
    const int64_t *act_q, *act_col, *pl_zcol, *pl_col;
    int64_t n_act, n_pl;
} hp_sens;

int hp_abi_version(void);

/* g (6) = dx/dt; J (6 x HP_NZ) = dg/dz if want_jac; aux (HP_N_AUX) if want_aux. */
int hp_rhs(const hp_model *ma, const double *x, const double *pm, const double *M,
           const double *Om, int want_jac, int want_aux, double *g, double *J, double *aux);

/* n RK4 steps of dt of [x, S] (S: 6 x k) in place, the magnet moving uniformly from the
 * step start; dpos, dvel, dM0, dOm: 3 x nq row-major, nq <= HP_MAX_NQ magnet-derivative
 * columns (the plant FMU: f, p, moment, then one per tangent direction).
 * *done = substeps done. */
int hp_advance(const hp_model *ma, double *x, double *S, int64_t k, int64_t n, double dt,
               const double *pos, const double *vel, const double *M0, const double *Om,
               int64_t nq, const double *dpos, const double *dvel, const double *dM0,
               const double *dOm, const hp_sens *sens, int64_t *done);

/* The body-frame 6 x 6 resistance matrix about the reference point (the CoM) at state x, for
 * the robot spinning about its axis at spin [rad/s] (only the gel depends on it). */
int hp_resistance_body(const hp_model *ma, const double *x, double spin, double *out);

/* R = Rz(c) Ry(b) Rx(a) (3 x 3) and, if want_d, dR/d(a, b, c) (3 x 3 x 3). */
void hp_rotation(double a, double b, double c, int want_d, double *R, double *dR);

/* Dipole field B at offset d of a dipole M, with dB/dd and dB/dM if want_jac. */
void hp_dipole_field(const double *d, const double *M, int want_jac, double *B, double *dB_dd,
                     double *dB_dM);

/* Force F = grad(m . B) on a dipole m at offset d, with its partials if want_jac. */
void hp_dipole_force(const double *d, const double *M, const double *m, int want_jac,
                     double *F, double *dF_dd, double *dF_dM, double *dF_dm);

/* exp([phi]x) and the left Jacobian of SO(3) (3 x 3 each). */
void hp_rodrigues(const double *phi, double *out);
void hp_left_jacobian(const double *phi, double *out);

#ifdef __cplusplus
}
#endif
#endif
