/* instance.h: the native FMU's instance, shared by the generic FMI layer (common.c, fmi2.c,
 * fmi3.c) and the model (plant.c, plant_setup.c).
 *
 * The variables' values live in a flat store indexed by value reference (the generated table
 * hp_vars.h); everything a step depends on is in inst_state, a flat struct, so an FMU state is a
 * copy of it (and its serialised form its bytes).  What the model builds from its parameters
 * (helix discretisation, resistance matrices) is rebuilt from the saved parameters on restore.
 */
#ifndef HP_INSTANCE_H
#define HP_INSTANCE_H

#include <stddef.h>
#include <stdint.h>

#include "hp_vars.h"
#include "helixplant_kernels.h"

#define HP_NTAN 4
#define HP_MSG 1024

/* lifecycle phases (as the pythonfmu plant names them in its messages) */
enum { PH_INSTANTIATED, PH_INIT_MODE, PH_INITIALISED, PH_TERMINATED };
/* statuses the model reports (mapped to fmi2Status / fmi3Status by the layer) */
enum { ST_OK, ST_WARNING, ST_DISCARD, ST_ERROR, ST_FATAL };

/* the actuator magnet at one instant (SI: m, m/s, A m^2, rad/s) */
typedef struct { double pos[3], vel[3], moment[3], spin[3]; } hp_magnet;

/* the model's dynamic state: everything a step depends on besides the variable values */
typedef struct {
    double x[6];                 /* state: CoM [m], ZYX Euler angles [rad] */
    double T[6][HP_NTAN];        /* state tangents d x / d lambda_k */
    int internal;                /* the internal magnet is in use (internal_magnet) */
    hp_magnet mag;               /* the internal magnet at the step start */
    int has_tmag;                /* internal magnet with non-zero input tangents */
    double tmag[HP_NTAN][12];    /* its tangent columns per direction (MAGNET order) */
    int64_t n_rhs;               /* right-hand-side evaluations so far */
    int valid, terminated;       /* the outcome contract (units/OUTCOMES.md), latched */
    int outcome;                 /* 0, or the first event's code */
    double outcome_time;         /* its simulated time [s] */
} hp_dyn;

typedef struct {
    double r[HV_NV];
    int32_t i[HV_NV];
    char s[HV_NV][HV_STRLEN];
    int phase, initialized, failed;
    int preview;                 /* -1 not tried since the last set, 0 refused, 1 done */
    int has_t;                   /* t_next known */
    double t_next, h_last;
    char failed_msg[HP_MSG];
    hp_dyn dyn;
} inst_state;

/* what setup builds from the parameters (owned arrays) */
typedef struct {
    int built;
    double params_r[HV_NV];      /* the parameter values it was built from */
    int32_t params_i[HV_NV];
    char params_s[HV_NV][HV_STRLEN];
    double theta[5], pr[HP_N_PR];
    int64_t flags[HP_N_FLAGS];
    double *points, *Gflat;
    double Wtail[36], Whead[36], head[3], cov[3], e_m[3], axis[3], n_if[3], gvec[3];
    double Minv_sat[72];
    int tan_seed[HP_NTAN];       /* z column of each direction's seed, -1 none */
    hp_model m;
} hp_static;

typedef void (*inst_logger_fn)(void *inst, int status, const char *category, const char *msg);

typedef struct {
    inst_state st;
    hp_static model;
    char *name;
    char *resources;             /* the resource location given at instantiation (or NULL) */
    int logging_on;
    inst_logger_fn log;          /* the layer's logger adapter */
    void *host;                  /* the layer's callback data */
} Instance;

/* ------------------------------------------------------------------ common.c (generic) */
void inst_log(Instance *I, int status, const char *fmt, ...);
void inst_init_values(Instance *I);
/* starts.c: resources/helixcosim_starts.json applied (a refusal logged and the instance failed) */
void inst_apply_packaged_starts(Instance *I, const char *resource_location);
/* refuse a call: logs "<name>: <call> refused in state '<phase>': <reason>" (status error),
 * marks the instance failed unless terminated; returns ST_ERROR */
int inst_refuse(Instance *I, const char *call, int mark_failed, const char *fmt, ...);
int inst_check_vr(Instance *I, const char *call, uint32_t vr, int type);
int inst_set_value(Instance *I, const char *call, uint32_t vr, int type, double r, int32_t i,
                   const char *s);
int inst_before_get(Instance *I);
int inst_setup_experiment(Instance *I, double start, int has_stop, double stop);
int inst_enter_init(Instance *I);
int inst_exit_init(Instance *I);
int inst_do_step(Instance *I, double t, double h);
int inst_terminate(Instance *I);
void inst_reset(Instance *I);
int inst_set_state(Instance *I, const inst_state *saved);
size_t inst_serialized_size(void);
void inst_serialize(const inst_state *s, unsigned char *out);
int inst_deserialize(Instance *I, const unsigned char *bytes, size_t n, inst_state *out);
const char *inst_phase_name(int phase);
/* Python's repr of a double (shortest round-trip, 'nan', '1e-05', '0.001'), into buf[32] */
const char *py_repr(double v, char *buf);

/* ------------------------------------------------------------------ the model */
/* the problems with the parameters, "; "-joined into msg (empty: valid); returns their number */
int model_check(Instance *I, char *msg, size_t n);
/* build the physics from the parameters and publish the initial outputs; ST_OK or ST_ERROR
 * with the reason in msg */
int model_setup(Instance *I, char *msg, size_t n);
/* rebuild only what the parameters determine (restoring a state); ST_OK or ST_ERROR */
int model_build(Instance *I, char *msg, size_t n);
/* one communication step; ST_OK, or ST_ERROR with the reason in msg (the state unchanged) */
int model_step(Instance *I, double t, double h, char *msg, size_t n);
void model_free(Instance *I);

#endif
