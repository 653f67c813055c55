/* plant.c: the native plant's set-up and step, as HelixPlant.setup / step / _publish and
 * helixplant.simulate (MagnetState.advanced, PlantIntegrator.advance / outputs) do them: the
 * magnet read from the inputs (or moved internally), the tangent directions of units/TANGENTS.md,
 * RK4 of [x, T] in the kernel's hp_advance with n = ceil(h / max_step) substeps, the outputs. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "instance.h"
#include "plant.h"


/* the generated value references must be laid out as the pythonfmu table lays them out */
typedef char vr_layout_check[
    (VR_magnet_wz - VR_magnet_x == 11 && VR_gamma0 - VR_x0 == 5 && VR_gamma - VR_x == 5 &&
     VR_Fm_z - VR_Fm_x == 2 && VR_Bz - VR_Bx == 2 && VR_axis_z - VR_axis_x == 2 && VR_tan3_param - VR_tan0_param == 3 &&
     VR_tan0_magnet_x + 12 * HP_NTAN - 1 == VR_tan3_magnet_wz &&
     VR_tan0_x + 6 * HP_NTAN - 1 == VR_tan3_gamma) ? 1 : -1];

void pl_cross(const double *a, const double *b, double *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

void pl_matvec3(const double *A, const double *v, double *out)
{
    for (int i = 0; i < 3; i++) out[i] = A[3 * i] * v[0] + A[3 * i + 1] * v[1] + A[3 * i + 2] * v[2];
}

void pl_list3(const double *v, char *buf, size_t n)
{
    char a[32], b[32], c[32];
    snprintf(buf, n, "[%s, %s, %s]", py_repr(v[0], a), py_repr(v[1], b), py_repr(v[2], c));
}

/* the kernel status as the error the pythonfmu plant reports (PlantModel.raise_status) */
void pl_status_message(Instance *I, int status, const double *x, const double *pm, char *msg,
                           size_t n)
{
    char b1[96], b2[96], b3[32];
    if (status == HP_ERR_EULER) {
        snprintf(msg, n, "beta = %s rad reached the Euler-angle singularity (|cos beta| < 1e-6); the "
                 "orientation cannot be represented by (alpha, beta, gamma) there", py_repr(x[4], b3));
    } else if (status == HP_ERR_MAGNET) {
        double Rm[9], head[3], pabs[3], d2 = 0.0;
        hp_rotation(x[3], x[4], x[5], 0, Rm, NULL);
        pl_matvec3(Rm, I->model.head, head);
        for (int j = 0; j < 3; j++) {
            head[j] += x[j];
            pabs[j] = INT(position_mode) == 1 ? pm[j] + x[j] : pm[j];
            d2 += (head[j] - pabs[j]) * (head[j] - pabs[j]);
        }
        pl_list3(pabs, b1, sizeof b1);
        pl_list3(head, b2, sizeof b2);
        snprintf(msg, n, "actuator magnet at %s m is at the robot's head (%s m): distance %s m", b1, b2,
                 py_repr(sqrt(d2), b3));
    } else if (status == HP_ERR_GEL) {
        snprintf(msg, n, "the gel's balance has no spin rate consistent with its Kelvin-Voigt "
                 "resistance (E_gel = %s Pa, eta_gel = %s Pa s): Newton on the spin rate did not "
                 "converge", py_repr(R(E_gel), b1), py_repr(R(eta_gel), b2));
    } else if (status == HP_ERR_SINGULAR) {
        snprintf(msg, n, "the resistance matrix at the state is singular");
    } else {
        snprintf(msg, n, "the state became non-finite (kernel status %d)", status);
    }
}

/* the magnet inputs (HelixPlant._read_magnet): 0 with the reason in msg when refused */
int pl_read_magnet(Instance *I, hp_magnet *mag, char *msg, size_t n)
{
    char b[96];
    const double *v = I->st.r + VR_magnet_x;
    for (int j = 0; j < 12; j++)
        if (!isfinite(v[j])) {
            snprintf(msg, n, "%s = %s is not finite", HV_VARS[VR_magnet_x + j].name, py_repr(v[j], b));
            return 0;
        }
    memcpy(mag->pos, v, sizeof mag->pos);
    memcpy(mag->vel, v + 3, sizeof mag->vel);
    memcpy(mag->moment, v + 6, sizeof mag->moment);
    memcpy(mag->spin, v + 9, sizeof mag->spin);
    double mm = mag->moment[0] * mag->moment[0] + mag->moment[1] * mag->moment[1] +
                mag->moment[2] * mag->moment[2];
    if (mm != 0.0) return 1;
    if (!I->st.i[VR_zero_moment_no_magnet]) {
        pl_list3(mag->moment, b, sizeof b);
        snprintf(msg, n, "actuator dipole moment (magnet_mx, magnet_my, magnet_mz) = %s is zero (an "
                 "unconnected magnet? set zero_moment_no_magnet = true if that means no magnet)", b);
        return 0;
    }
    /* no magnet: field, force and torque are zero; the magnet is put 1 km away */
    mag->pos[0] = 1e3; mag->pos[1] = mag->pos[2] = 0.0;
    if (!INT(position_mode)) for (int j = 0; j < 3; j++) mag->pos[j] += I->st.dyn.x[j];
    for (int j = 0; j < 3; j++) mag->vel[j] = mag->moment[j] = 0.0;
    return 1;
}

/* the directions' input tangents (HelixPlant._read_tangents): 1 with them in tan, 0 when all are
 * zero or the magnet is absent, -1 refused (a non-finite value) */
int pl_read_tangents(Instance *I, const hp_magnet *mag, double tan[HP_NTAN][12], char *msg,
                         size_t n)
{
    const double *v = I->st.r + VR_tan0_magnet_x;
    int any = 0;
    char b[32];
    for (int j = 0; j < 12 * HP_NTAN; j++) any |= v[j] != 0.0;
    if (!any) return 0;
    for (int j = 0; j < 12 * HP_NTAN; j++)
        if (!isfinite(v[j])) {
            snprintf(msg, n, "%s = %s is not finite", HV_VARS[VR_tan0_magnet_x + j].name, py_repr(v[j], b));
            return -1;
        }
    if (mag->moment[0] * mag->moment[0] + mag->moment[1] * mag->moment[1] +
        mag->moment[2] * mag->moment[2] == 0.0) return 0;
    memcpy(tan, v, sizeof(double) * 12 * HP_NTAN);
    return 1;
}

/* MagnetState.advanced: the magnet after moving and spinning uniformly for tau; the tangent
 * columns with it when tan is given (d_pos += tau d_vel, d_M = Rot d_M - tau [M]x J_l d_spin) */
void pl_advance_magnet(hp_magnet *mag, double tau, double (*tan)[12])
{
    double phi[3], Rot[9], M[3];
    for (int j = 0; j < 3; j++) phi[j] = mag->spin[j] * tau;
    hp_rodrigues(phi, Rot);
    pl_matvec3(Rot, mag->moment, M);
    if (tan) {
        double Jl[9], S[9] = {0.0, -M[2], M[1], M[2], 0.0, -M[0], -M[1], M[0], 0.0}, SJ[9];
        hp_left_jacobian(phi, Jl);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                SJ[3 * i + j] = S[3 * i] * Jl[j] + S[3 * i + 1] * Jl[3 + j] + S[3 * i + 2] * Jl[6 + j];
        for (int d = 0; d < HP_NTAN; d++) {
            double *t = tan[d], dm[3], corr[3];
            for (int j = 0; j < 3; j++) t[j] = t[j] + tau * t[3 + j];
            pl_matvec3(Rot, t + 6, dm);
            if (tau != 0.0) {
                pl_matvec3(SJ, t + 9, corr);
                for (int j = 0; j < 3; j++) dm[j] = dm[j] - tau * corr[j];
            }
            memcpy(t + 6, dm, sizeof dm);
        }
    }
    for (int j = 0; j < 3; j++) mag->pos[j] = mag->pos[j] + mag->vel[j] * tau;
    memcpy(mag->moment, M, sizeof M);
}

/* publish the state and its tangents only (HelixPlant._publish_state) */
void pl_publish_state(Instance *I)
{
    for (int j = 0; j < 6; j++) I->st.r[VR_x + j] = I->st.dyn.x[j];
    for (int k = 0; k < HP_NTAN; k++)
        for (int s = 0; s < 6; s++) I->st.r[VR_tan0_x + 6 * k + s] = I->st.dyn.T[s][k];
}

/* every output at the current state with the magnet at mag (HelixPlant._publish); a kernel
 * status other than HP_OK is returned with nothing published */
int pl_publish(Instance *I, const hp_magnet *mag, double *aux_out)
{
    const double *x = I->st.dyn.x;
    double g[6], aux[HP_N_AUX], dvel[3], w[3], Bdot[3], t1[3], t2[3], fr[3] = {0, 0, 0};
    int status = hp_rhs(&I->model.m, x, mag->pos, mag->moment, mag->spin, 0, 1, g, NULL, aux);
    if (status != HP_OK) return status;
    double *r = I->st.r;
    for (int j = 0; j < 3; j++)
        dvel[j] = aux[HP_AUX_HEADV + j] - (mag->vel[j] + (INT(position_mode) == 1 ? aux[HP_AUX_U + j] : 0.0));
    pl_cross(mag->spin, mag->moment, w);
    pl_matvec3(aux + HP_AUX_DBDD, dvel, t1);
    pl_matvec3(aux + HP_AUX_DBDM, w, t2);
    for (int j = 0; j < 3; j++) Bdot[j] = t1[j] + t2[j];
    const double *B = aux + HP_AUX_B;
    double BB = B[0] * B[0] + B[1] * B[1] + B[2] * B[2];
    if (BB > 0.0) {
        pl_cross(B, Bdot, fr);
        for (int j = 0; j < 3; j++) fr[j] /= BB;
    }
    pl_publish_state(I);
    for (int j = 0; j < 3; j++) {
        r[VR_vx + j] = aux[HP_AUX_U + j];
        r[VR_wx + j] = aux[HP_AUX_W + j];
        r[VR_axis_x + j] = aux[HP_AUX_AXIS + j];
        r[VR_Bx + j] = B[j];
        r[VR_field_rate_x + j] = fr[j];
        r[VR_Fm_x + j] = aux[HP_AUX_FM + j];
    }
    const double *om = aux + HP_AUX_W, *ax = aux + HP_AUX_AXIS;
    r[VR_spin_rate] = om[0] * ax[0] + om[1] * ax[1] + om[2] * ax[2];
    r[VR_tail_fraction] = aux[HP_AUX_TAIL];
    I->st.i[VR_head_medium] = aux[HP_AUX_HEADSIG] > 0.5 ? 2 : 1;
    I->st.i[VR_n_rhs] = (int32_t)I->st.dyn.n_rhs;
    if (aux_out) memcpy(aux_out, aux, sizeof aux);
    return HP_OK;
}

int model_setup(Instance *I, char *msg, size_t n)
{
    hp_dyn *d = &I->st.dyn;
    if (model_build(I, msg, n) != ST_OK) return ST_ERROR;
    memset(d, 0, sizeof *d);
    d->valid = 1;
    memcpy(d->x, I->st.r + VR_x0, sizeof d->x);
    if (I->st.i[VR_internal_magnet]) {
        char why[HP_MSG];
        if (!pl_read_magnet(I, &d->mag, why, sizeof why)) {
            snprintf(msg, n, "FmuInputError: %s", why);
            return ST_ERROR;
        }
        int t = pl_read_tangents(I, &d->mag, d->tmag, why, sizeof why);
        if (t < 0) {
            snprintf(msg, n, "FmuInputError: %s", why);
            return ST_ERROR;
        }
        d->internal = 1;
        d->has_tmag = t == 1;
        int status = pl_publish(I, &d->mag, NULL);
        if (status != HP_OK) {
            pl_status_message(I, status, d->x, d->mag.pos, why, sizeof why);
            snprintf(msg, n, "%s", why);
            return ST_ERROR;
        }
        return ST_OK;
    }
    hp_magnet mag;
    char why[HP_MSG];
    if (!pl_read_magnet(I, &mag, why, sizeof why)) {  /* checked when the first step reads them */
        pl_publish_state(I);
        return ST_OK;
    }
    int status = pl_publish(I, &mag, NULL);
    if (status == HP_ERR_MAGNET) pl_publish_state(I);  /* the magnet at the robot: the step decides */
    else if (status != HP_OK) {
        pl_status_message(I, status, d->x, mag.pos, msg, n);
        return ST_ERROR;
    }
    return ST_OK;
}
