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
#define HP_ABI_VERSION 4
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
       HP_ERR_SINGULAR = 4, HP_ERR_NOMEM = 5, HP_ERR_ARGS = 6, HP_ERR_GEL = 7,
       HP_ERR_TOLERANCE = 8 };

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

/* Options of hp_step (SI units). */
typedef struct {
    double rtol;            /* relative tolerance of the local error estimate [1] */
    double atol_pos;        /* absolute tolerance of x, y, z [m] */
    double atol_ang;        /* absolute tolerance of alpha, beta, gamma [rad] */
    double max_step;        /* largest substep of the first attempt [s]: n = ceil(h / max_step) */
    int64_t max_substeps;   /* most substeps of one communication step */
    double magnet_radius;   /* the magnet's disk radius [m] (0 with magnet_height 0: a point) */
    double magnet_height;   /* the disk's height along its spin axis [m] */
    double head_radius;     /* the head sphere's radius [m] (the contact test) */
    double tail_radius;     /* the filament radius [m]: the tail points are inflated by it */
} hp_step_opts;

/* What hp_step did (every field written on every return). */
typedef struct {
    int64_t substeps;       /* substeps of the accepted attempt (up to a contact); on
                               HP_ERR_TOLERANCE those of the last attempt */
    int64_t rejected;       /* attempts rejected and redone with more substeps */
    int64_t n_rhs;          /* right-hand-side evaluations of the call */
    double err;             /* largest scaled error of the accepted substeps (<= 1), or of the
                               substep that failed (inf: non-finite or a stage inside the body) */
    double advanced;        /* time advanced [s]: h, the contact time, or on failure the time
                               within the step of the failing substep's start */
    double distance;        /* head centre to magnet centre at the end (failure: at the failing
                               substep's start) [m] */
    int contact;            /* 0 none, 1 the head sphere touched the body, 2 a tail point did */
} hp_step_info;

/* One communication step of length h of [x, S] (S: 6 x k, as hp_advance), the magnet moving
 * uniformly from the step start, by classical RK4 substeps with an embedded error estimate of
 * the state: k5 = g(x_new) (the next substep's k1, FSAL) and e = dt/6 (k4 - k5), the
 * difference to the third-order companion with weights (1/6, 1/3, 1/3, 0, 1/6): O(dt^4) per
 * substep.  Scaled per component: |e_i| / (atol_i + rtol max(|x_i|, |x_i new|)).
 * First attempt n = ceil(h / max_step) equal substeps (bit-identical to hp_advance then); a
 * substep with scaled error > 1, a non-finite value or a stage whose head centre is inside the
 * magnet's body rejects the attempt: the step is redone from its start with
 * max(2 n, ceil(n (err / 0.5)^(1/4))) substeps, at most max_substeps; failing at max_substeps
 * returns HP_ERR_TOLERANCE.  The tangents S are integrated on the same accepted substeps.
 * The magnet's body: a disk of magnet_radius x magnet_height centred at the magnet position,
 * its axis along Om (for Om = 0 its bounding sphere); after every accepted substep the head
 * sphere and the tail points (inflated by tail_radius) are tested against it: on contact the
 * step stops there (info->contact, info->advanced) with that substep's end state (touching
 * at the step start already: contact with advanced = 0 and nothing integrated).
 * On any status other than HP_OK the state x, S is as on entry. */
int hp_step(const hp_model *ma, double *x, double *S, int64_t k, double h, const double *pos,
            const double *vel, const double *M0, const double *Om, int64_t nq, const double *dpos,
            const double *dvel, const double *dM0, const double *dOm, const hp_sens *sens,
            const hp_step_opts *opts, hp_step_info *info);

/* Signed distance [m] of point p from a disk of radius and height centred at c with its axis
 * along axis (need not be unit; NULL or zero: the bounding sphere of radius
 * sqrt(radius^2 + height^2 / 4)); negative inside (minus the depth). */
double hp_body_distance(const double *p, const double *c, const double *axis, double radius,
                        double height);

/* The robot's Reynolds number |U| length rho / eta: U (3) the CoM velocity [m/s], head_sigma
 * the head's medium-2 weight (aux[HP_AUX_HEADSIG]), length the robot's length [m]; rho and eta
 * mixed linearly by head_sigma between medium 1 (rho1, eta1) and medium 2 (rho2, and eta2,
 * or eta_gel, the gel's viscous part, in the gel). */
double hp_reynolds(const hp_model *ma, const double *U, double head_sigma, double length);

/* 1 when all six states are bit-identical before and after a step while the magnet's moment
 * M (3) is non-zero ("stalled"), else 0. */
int hp_stalled(const double *x_before, const double *x_after, const double *M);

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
