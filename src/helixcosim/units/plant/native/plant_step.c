/* plant_step.c: the native plant's communication step (HelixPlant.step / _opts /
 * _admissibility, PlantIntegrator.step): the magnet inputs or the internal magnet, the tangent
 * directions as kernel columns, the kernel's error-controlled hp_step of [x, T] (with the contact
 * with the magnet's body), the magnet moved to where the step ended, the outputs published, and
 * the outcome contract of units/OUTCOMES.md (valid, terminated, outcome, outcome_time). */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "instance.h"
#include "plant.h"

enum { OUT_REACHED_MAGNET = 1, OUT_REYNOLDS = 2, OUT_STALLED = 3 };

/* PlantIntegrator.step: one hp_step of [x, T_dirs] over h; the state stays on failure */
static int integrate(Instance *I, double t, double h, const hp_magnet *mag, double (*tan)[12],
                     const hp_step_opts *opts, hp_step_info *info, char *msg, size_t n)
{
    hp_dyn *d = &I->st.dyn;
    int dirs[HP_NTAN], k = 0;
    char b1[32], b2[32], b3[32], b4[32], b5[32];
    for (int c = 0; c < HP_NTAN; c++) {
        int active = I->model.tan_seed[c] >= 0;
        for (int s = 0; s < 6; s++) active |= d->T[s][c] != 0.0;
        if (tan) for (int j = 0; j < 12; j++) active |= tan[c][j] != 0.0;
        if (active) dirs[k++] = c;
    }
    int64_t nq = NQ + k, act_q[HP_NTAN], act_col[HP_NTAN], pl_z[HP_NTAN], pl_col[HP_NTAN], n_pl = 0;
    double S[6 * HP_NTAN + 1], D[4][3 * (NQ + HP_NTAN)], x[6];
    memset(D, 0, sizeof D);
    for (int j = 0; j < k; j++) {
        int c = dirs[j];
        for (int s = 0; s < 6; s++) S[s * k + j] = d->T[s][c];
        act_q[j] = NQ + j;
        act_col[j] = j;
        if (I->model.tan_seed[c] >= 0) { pl_z[n_pl] = I->model.tan_seed[c]; pl_col[n_pl++] = j; }
        if (tan)
            for (int a = 0; a < 4; a++)
                for (int i = 0; i < 3; i++) D[a][i * nq + NQ + j] = tan[c][3 * a + i];
    }
    hp_sens sens = {act_q, act_col, pl_z, pl_col, k, n_pl};
    memcpy(x, d->x, sizeof x);
    int status = hp_step(&I->model.m, x, S, k, h, mag->pos, mag->vel, mag->moment, mag->spin, nq,
                         D[0], D[1], D[2], D[3], &sens, opts, info);
    if (status == HP_ERR_TOLERANCE) {
        char bt[32], ba[32];
        snprintf(msg, n, "at t = %s s (step from t = %s s): the RK4 substeps cannot meet the tolerance "
                 "(rtol = %s, atol = %s m, atol_angle = %s rad) within max_substeps = %lld: %s s into the "
                 "step the scaled error estimate is %.4g with %lld substeps, the robot's head %.4g m from "
                 "the magnet's centre", py_repr(t + info->advanced, bt), py_repr(t, b2), py_repr(R(rtol), b3),
                 py_repr(R(atol), b4), py_repr(R(atol_angle), b5), (long long)opts->max_substeps,
                 py_repr(info->advanced, ba), info->err, (long long)info->substeps, info->distance);
        return ST_ERROR;
    }
    if (status != HP_OK) {
        char why[HP_MSG];
        pl_status_message(I, status, x, mag->pos, why, sizeof why);
        snprintf(msg, n, "step from t = %s s: %s", py_repr(t, b1), why);
        return ST_ERROR;
    }
    d->n_rhs += info->n_rhs;
    memcpy(d->x, x, sizeof x);
    for (int j = 0; j < k; j++)
        for (int s = 0; s < 6; s++) d->T[s][dirs[j]] = S[s * k + j];
    return ST_OK;
}

/* HelixPlant._opts: the step's options; 0 (with the reason) when max_step needs more than
 * max_substeps substeps for this h */
static int step_options(Instance *I, double h, hp_step_opts *o, char *msg, size_t n)
{
    char b1[32], b2[32];
    double max_step = R(max_step);
    int64_t nsub = (int64_t)ceil(h / max_step - 1e-9), cap = INT(max_substeps);
    if (nsub < 1) nsub = 1;
    if (nsub > cap) {
        snprintf(msg, n, "max_step = %s s needs %lld RK4 substeps for the communication step h = %s s "
                 "(max_substeps = %lld)", py_repr(max_step, b1), (long long)nsub, py_repr(h, b2),
                 (long long)cap);
        return 0;
    }
    o->rtol = R(rtol);
    o->atol_pos = R(atol);
    o->atol_ang = R(atol_angle);
    o->max_step = max_step;
    o->max_substeps = cap;
    o->magnet_radius = R(magnet_radius);
    o->magnet_height = R(magnet_height);
    o->head_radius = R(head_radius);
    o->tail_radius = R(filament_radius);
    return 1;
}

/* HelixPlant._admissibility: the outcome events of this step, one warning each */
static void admissibility(Instance *I, double t, double h, const hp_step_info *info, const double *aux,
                          const double *x_before, const hp_magnet *mag)
{
    hp_dyn *d = &I->st.dyn;
    char b2[32], b3[32], b4[32];
    const double *U = aux + HP_AUX_U;
    double length = R(length) + 2.0 * R(head_radius);  /* PlantModel.robot_length */
    double re = hp_reynolds(&I->model.m, U, aux[HP_AUX_HEADSIG], length);
    I->st.r[VR_reynolds] = re;
    int codes[3], ne = 0;
    double times[3];
    char msgs[3][HP_MSG];
    if (info->contact) {
        d->terminated = 1;
        double tc = t + info->advanced;
        snprintf(msgs[ne], HP_MSG, "the robot reached the magnet at t = %.6g s: head %.4g m from the magnet's "
                 "centre (%s touched the %s m x %s m disk); the run ends here and the state is held",
                 tc, info->distance, info->contact == 1 ? "its head" : "a point of its tail",
                 py_repr(R(magnet_radius), b2), py_repr(R(magnet_height), b3));
        codes[ne] = OUT_REACHED_MAGNET;
        times[ne++] = tc;
    }
    if (d->valid && !info->contact && !(re <= R(max_reynolds))) {
        d->valid = 0;
        double speed = sqrt(U[0] * U[0] + U[1] * U[1] + U[2] * U[2]);
        snprintf(msgs[ne], HP_MSG, "the robot left the Stokes regime at t = %.6g s: Reynolds number %.4g > "
                 "max_reynolds = %s (speed %.4g m/s, length %.4g m); the results from here are not valid",
                 t + info->advanced, re, py_repr(R(max_reynolds), b2), speed, length);
        codes[ne] = OUT_REYNOLDS;
        times[ne++] = t + info->advanced;
    }
    if (d->valid && !info->contact && hp_stalled(x_before, d->x, mag->moment)) {
        d->valid = 0;
        snprintf(msgs[ne], HP_MSG, "the robot's state stalled at t = %.6g s: all six states are unchanged over "
                 "the step from t = %s s while the magnet acts (moment non-zero); the results from here are "
                 "not valid", t + h, py_repr(t, b4));
        codes[ne] = OUT_STALLED;
        times[ne++] = t + h;
    }
    for (int e = 0; e < ne; e++) {
        if (d->outcome == 0) { d->outcome = codes[e]; d->outcome_time = times[e]; }
        inst_log(I, ST_WARNING, "%s: %s", I->name, msgs[e]);
    }
    I->st.i[VR_valid] = d->valid;
    I->st.i[VR_terminated] = d->terminated;
    I->st.i[VR_outcome] = d->outcome;
    I->st.r[VR_outcome_time] = d->outcome_time;
}

int model_step(Instance *I, double t, double h, char *msg, size_t n)
{
    hp_dyn *d = &I->st.dyn;
    hp_magnet mag;
    double tanbuf[HP_NTAN][12], (*tan)[12] = NULL, aux[HP_N_AUX], x_before[6];
    if (d->terminated) {  /* hold the state and the outputs (units/OUTCOMES.md) */
        I->st.i[VR_substeps] = 0;
        I->st.r[VR_error_estimate] = 0.0;
        return ST_OK;
    }
    if (d->internal) {
        mag = d->mag;
        if (d->has_tmag) tan = d->tmag;
    } else {
        if (!pl_read_magnet(I, &mag, msg, n)) return ST_ERROR;
        int r = pl_read_tangents(I, &mag, tanbuf, msg, n);
        if (r < 0) return ST_ERROR;
        if (r) tan = tanbuf;
    }
    hp_step_opts opts;
    hp_step_info info;
    if (!step_options(I, h, &opts, msg, n)) return ST_ERROR;
    memcpy(x_before, d->x, sizeof x_before);
    if (integrate(I, t, h, &mag, tan, &opts, &info, msg, n) != ST_OK) return ST_ERROR;
    hp_magnet end = mag;
    pl_advance_magnet(&end, info.advanced, NULL);
    if (d->internal) {
        hp_magnet next = mag;
        pl_advance_magnet(&next, h, d->has_tmag ? d->tmag : NULL);
        d->mag = next;
    }
    int status = pl_publish(I, &end, aux);
    if (status != HP_OK) {
        pl_status_message(I, status, d->x, end.pos, msg, n);
        return ST_ERROR;
    }
    I->st.i[VR_substeps] = (int32_t)info.substeps;
    I->st.r[VR_error_estimate] = info.err;
    admissibility(I, t, h, &info, aux, x_before, &mag);
    return ST_OK;
}
