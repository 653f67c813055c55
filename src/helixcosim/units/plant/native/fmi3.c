/* fmi3.c: the FMI 3.0 co-simulation functions of the native plant, a thin layer over common.c
 * (the same model and value store as fmi2.c).  Float64 / Int32 / Boolean / String are the FMI 2
 * Real / Integer / Boolean / String variables; the independent variable time (HV_TIME_VR, of the
 * pythonfmu3 HelixPlant3's description) is the end of the last completed step.  Model exchange,
 * scheduled execution, clocks, event mode and derivatives return fmi3Error with a logged reason. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"

#ifndef HV_TIME_VR
#error "HV_TIME_VR (the value reference of the independent variable time) must be defined"
#endif

typedef struct {
    Instance inst;               /* first: an fmi3Instance is an Instance */
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback logger;
} Fmi3Instance;

static const fmi3Status STATUS[5] = {fmi3OK, fmi3Warning, fmi3Discard, fmi3Error, fmi3Fatal};

static void fmi3_log_adapter(void *inst, int status, const char *category, const char *msg)
{
    Fmi3Instance *F = inst;
    if (!F->logger || (status < ST_WARNING && !F->inst.logging_on)) return;
    F->logger(F->env, STATUS[status], category, msg);
}

#define INST ((Instance *)c)
#define CHECK_C() do { if (!c) return fmi3Error; } while (0)

static fmi3Status unsupported(fmi3Instance c, const char *call, const char *why)
{
    CHECK_C();
    inst_log(INST, ST_ERROR, "%s: %s is not supported by HelixPlantNative3: %s", INST->name, call, why);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String cats[])
{
    (void)n; (void)cats;
    CHECK_C();
    INST->logging_on = on != 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resources,
                                         fmi3Boolean visible, fmi3Boolean logging, fmi3Boolean event_mode,
                                         fmi3Boolean early_return, const fmi3ValueReference req[],
                                         size_t nreq, fmi3InstanceEnvironment env,
                                         fmi3LogMessageCallback logger, fmi3IntermediateUpdateCallback upd)
{
    (void)visible; (void)early_return; (void)req; (void)nreq; (void)upd;
    char msg[512];
    const char *nm = name ? name : "";
    if (!token || strcmp(token, HV_GUID) != 0 || event_mode) {
        if (logger) {
            snprintf(msg, sizeof msg, "%s: fmi3InstantiateCoSimulation refused: %s", nm,
                     event_mode ? "event mode is not supported (eventModeUsed must be false)"
                                : "the instantiation token is not this FMU's");
            logger(env, fmi3Error, "logStatusError", msg);
        }
        return NULL;
    }
    Fmi3Instance *F = calloc(1, sizeof *F);
    if (!F || !(F->inst.name = malloc(strlen(nm) + 1))) { free(F); return NULL; }
    strcpy(F->inst.name, nm);
    F->env = env;
    F->logger = logger;
    F->inst.log = fmi3_log_adapter;
    F->inst.logging_on = logging != 0;
    inst_init_values(&F->inst);
    if (resources && (F->inst.resources = malloc(strlen(resources) + 1))) strcpy(F->inst.resources, resources);
    inst_apply_packaged_starts(&F->inst, F->inst.resources);
    return F;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resources,
                                          fmi3Boolean visible, fmi3Boolean logging,
                                          fmi3InstanceEnvironment env, fmi3LogMessageCallback logger)
{
    (void)token; (void)resources; (void)visible; (void)logging;
    if (logger) logger(env, fmi3Error, "logStatusError", "fmi3InstantiateModelExchange refused: "
                       "HelixPlantNative3 is a co-simulation FMU only");
    (void)name;
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resources,
                                               fmi3Boolean visible, fmi3Boolean logging,
                                               fmi3InstanceEnvironment env, fmi3LogMessageCallback logger,
                                               fmi3ClockUpdateCallback cu, fmi3LockPreemptionCallback lp,
                                               fmi3UnlockPreemptionCallback up)
{
    (void)name; (void)token; (void)resources; (void)visible; (void)logging; (void)cu; (void)lp; (void)up;
    if (logger) logger(env, fmi3Error, "logStatusError", "fmi3InstantiateScheduledExecution refused: "
                       "HelixPlantNative3 is a co-simulation FMU only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance c)
{
    if (!c) return;
    model_free(INST);
    free(INST->name);
    free(INST->resources);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean tol_defined, fmi3Float64 tol,
                                       fmi3Float64 start, fmi3Boolean stop_defined, fmi3Float64 stop)
{
    (void)tol_defined; (void)tol;
    CHECK_C();
    int st = inst_setup_experiment(INST, start, stop_defined, stop);
    if (st != ST_OK) return STATUS[st];
    return STATUS[inst_enter_init(INST)];
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { CHECK_C(); return STATUS[inst_exit_init(INST)]; }
fmi3Status fmi3Terminate(fmi3Instance c) { CHECK_C(); return STATUS[inst_terminate(INST)]; }
fmi3Status fmi3Reset(fmi3Instance c) { CHECK_C(); inst_reset(INST); return fmi3OK; }
fmi3Status fmi3EnterEventMode(fmi3Instance c) { return unsupported(c, "fmi3EnterEventMode", "no events"); }
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return unsupported(c, "fmi3EnterStepMode", "no event mode"); }

/* ------------------------------------------------------------------ values */
static double time_now(const Instance *I) { return I->st.has_t ? I->st.t_next : 0.0; }

#define GETTER(NAME, CTYPE, TYPE, EXPR, TIME)                                                   \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, CTYPE value[], size_t nv) \
    {                                                                                           \
        CHECK_C();                                                                              \
        int worst = ST_OK;                                                                      \
        if (nv != n) return STATUS[inst_refuse(INST, #NAME, 0, "%zu values for %zu value references", nv, n)]; \
        inst_before_get(INST);                                                                  \
        for (size_t j = 0; j < n; j++) {                                                        \
            TIME                                                                                \
            if (inst_check_vr(INST, #NAME, vr[j], TYPE) != ST_OK) { worst = ST_ERROR; continue; } \
            value[j] = EXPR;                                                                    \
        }                                                                                       \
        return STATUS[worst];                                                                   \
    }

GETTER(fmi3GetFloat64, fmi3Float64, HV_REAL, INST->st.r[vr[j]],
       if (vr[j] == HV_TIME_VR) { value[j] = time_now(INST); continue; })
GETTER(fmi3GetInt32, fmi3Int32, HV_INTEGER, INST->st.i[vr[j]], )
GETTER(fmi3GetBoolean, fmi3Boolean, HV_BOOLEAN, INST->st.i[vr[j]] != 0, )
GETTER(fmi3GetString, fmi3String, HV_STRING, INST->st.s[vr[j]], )

#define SETTER(NAME, CTYPE, TYPE, R, I, S)                                                      \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const CTYPE value[], size_t nv) \
    {                                                                                           \
        CHECK_C();                                                                              \
        int worst = ST_OK;                                                                      \
        if (nv != n) return STATUS[inst_refuse(INST, #NAME, 0, "%zu values for %zu value references", nv, n)]; \
        for (size_t j = 0; j < n; j++) {                                                        \
            if (vr[j] == HV_TIME_VR) {                                                          \
                worst = inst_refuse(INST, #NAME, 1, "time is the independent variable and cannot be set"); \
                continue;                                                                       \
            }                                                                                   \
            if (inst_set_value(INST, #NAME, vr[j], TYPE, R, I, S) != ST_OK) worst = ST_ERROR;   \
        }                                                                                       \
        return STATUS[worst];                                                                   \
    }

SETTER(fmi3SetFloat64, fmi3Float64, HV_REAL, value[j], 0, NULL)
SETTER(fmi3SetInt32, fmi3Int32, HV_INTEGER, 0.0, value[j], NULL)
SETTER(fmi3SetBoolean, fmi3Boolean, HV_BOOLEAN, 0.0, value[j] ? 1 : 0, NULL)
SETTER(fmi3SetString, fmi3String, HV_STRING, 0.0, 0, value[j])

/* the types the plant has no variables of: an empty call is fine, any reference is refused */
#define NO_TYPE(GET, SET, CTYPE, TNAME)                                                         \
    fmi3Status GET(fmi3Instance c, const fmi3ValueReference vr[], size_t n, CTYPE value[], size_t nv) \
    {                                                                                           \
        (void)value; (void)nv; CHECK_C();                                                       \
        if (!n) return fmi3OK;                                                                  \
        return STATUS[inst_refuse(INST, #GET, 1, "value reference %u is not a " TNAME " variable " \
                                  "(HelixPlantNative3 has none)", vr[0])];                      \
    }                                                                                           \
    fmi3Status SET(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const CTYPE value[], size_t nv) \
    {                                                                                           \
        (void)value; (void)nv; CHECK_C();                                                       \
        if (!n) return fmi3OK;                                                                  \
        return STATUS[inst_refuse(INST, #SET, 1, "value reference %u is not a " TNAME " variable " \
                                  "(HelixPlantNative3 has none)", vr[0])];                      \
    }

NO_TYPE(fmi3GetFloat32, fmi3SetFloat32, fmi3Float32, "Float32")
NO_TYPE(fmi3GetInt8, fmi3SetInt8, fmi3Int8, "Int8")
NO_TYPE(fmi3GetUInt8, fmi3SetUInt8, fmi3UInt8, "UInt8")
NO_TYPE(fmi3GetInt16, fmi3SetInt16, fmi3Int16, "Int16")
NO_TYPE(fmi3GetUInt16, fmi3SetUInt16, fmi3UInt16, "UInt16")
NO_TYPE(fmi3GetUInt32, fmi3SetUInt32, fmi3UInt32, "UInt32")
NO_TYPE(fmi3GetInt64, fmi3SetInt64, fmi3Int64, "Int64")
NO_TYPE(fmi3GetUInt64, fmi3SetUInt64, fmi3UInt64, "UInt64")

fmi3Status fmi3GetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, size_t sizes[],
                         fmi3Binary values[], size_t nv)
{
    (void)vr; (void)sizes; (void)values; (void)nv;
    return n ? unsupported(c, "fmi3GetBinary", "no Binary variables") : fmi3OK;
}

fmi3Status fmi3SetBinary(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const size_t sizes[],
                         const fmi3Binary values[], size_t nv)
{
    (void)vr; (void)sizes; (void)values; (void)nv;
    return n ? unsupported(c, "fmi3SetBinary", "no Binary variables") : fmi3OK;
}

fmi3Status fmi3GetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Clock v[])
{
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi3GetClock", "no clocks") : fmi3OK;
}

fmi3Status fmi3SetClock(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[])
{
    (void)vr; (void)v;
    return n ? unsupported(c, "fmi3SetClock", "no clocks") : fmi3OK;
}

/* ------------------------------------------------------------------ FMU state */
fmi3Status fmi3GetFMUState(fmi3Instance c, fmi3FMUState *state)
{
    CHECK_C();
    if (!state) return fmi3Error;
    inst_state *s = *state ? (inst_state *)*state : malloc(sizeof *s);
    if (!s) return STATUS[inst_refuse(INST, "fmi3GetFMUState", 0, "out of memory")];
    *s = INST->st;
    *state = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance c, fmi3FMUState state)
{
    CHECK_C();
    if (!state) return STATUS[inst_refuse(INST, "fmi3SetFMUState", 0, "NULL state")];
    return STATUS[inst_set_state(INST, (const inst_state *)state)];
}

fmi3Status fmi3FreeFMUState(fmi3Instance c, fmi3FMUState *state)
{
    CHECK_C();
    if (state) { free(*state); *state = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance c, fmi3FMUState state, size_t *size)
{
    (void)state;
    CHECK_C();
    if (!size) return fmi3Error;
    *size = inst_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance c, fmi3FMUState state, fmi3Byte bytes[], size_t size)
{
    CHECK_C();
    if (!state || !bytes || size < inst_serialized_size())
        return STATUS[inst_refuse(INST, "fmi3SerializeFMUState", 0, "expected a state and %zu bytes, got %zu",
                                  inst_serialized_size(), size)];
    inst_serialize((const inst_state *)state, (unsigned char *)bytes);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance c, const fmi3Byte bytes[], size_t size, fmi3FMUState *state)
{
    CHECK_C();
    if (!state) return fmi3Error;
    inst_state *s = malloc(sizeof *s);
    if (!s) return fmi3Error;
    if (inst_deserialize(INST, (const unsigned char *)bytes, size, s) != ST_OK) { free(s); return fmi3Error; }
    *state = s;
    return fmi3OK;
}

/* ------------------------------------------------------------------ stepping */
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior,
                      fmi3Boolean *event, fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last)
{
    (void)no_prior;
    CHECK_C();
    int st = inst_do_step(INST, t, h);
    if (event) *event = fmi3False;
    if (terminate) *terminate = fmi3False;
    if (early) *early = fmi3False;
    if (last) *last = st == ST_OK ? t + h : t;
    return STATUS[st];
}

/* ------------------------------------------------------------------ unsupported */
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance c, fmi3ValueReference vr, size_t *n)
{
    (void)vr; (void)n;
    return unsupported(c, "fmi3GetNumberOfVariableDependencies", "see the ModelStructure");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance c, fmi3ValueReference d, size_t e[], fmi3ValueReference i[],
                                       size_t ei[], fmi3DependencyKind k[], size_t n)
{
    (void)d; (void)e; (void)i; (void)ei; (void)k; (void)n;
    return unsupported(c, "fmi3GetVariableDependencies", "see the ModelStructure");
}

#define NO_DERIVATIVE(NAME)                                                                      \
    fmi3Status NAME(fmi3Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], \
                    size_t nk, const fmi3Float64 seed[], size_t ns, fmi3Float64 sens[], size_t nsens) \
    {                                                                                            \
        (void)u; (void)nu; (void)k; (void)nk; (void)seed; (void)ns; (void)sens; (void)nsens;    \
        return unsupported(c, #NAME, "the sensitivities are the tan{k}_* variables (units/TANGENTS.md)"); \
    }
NO_DERIVATIVE(fmi3GetDirectionalDerivative)
NO_DERIVATIVE(fmi3GetAdjointDerivative)

fmi3Status fmi3EnterConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3EnterConfigurationMode", "no structural parameters"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance c) { return unsupported(c, "fmi3ExitConfigurationMode", "no structural parameters"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[],
                                  fmi3IntervalQualifier q[])
{ (void)vr; (void)n; (void)iv; (void)q; return unsupported(c, "fmi3GetIntervalDecimal", "no clocks"); }
fmi3Status fmi3GetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 cnt[],
                                   fmi3UInt64 res[], fmi3IntervalQualifier q[])
{ (void)vr; (void)n; (void)cnt; (void)res; (void)q; return unsupported(c, "fmi3GetIntervalFraction", "no clocks"); }
fmi3Status fmi3GetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[])
{ (void)vr; (void)n; (void)s; return unsupported(c, "fmi3GetShiftDecimal", "no clocks"); }
fmi3Status fmi3GetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 cnt[],
                                fmi3UInt64 res[])
{ (void)vr; (void)n; (void)cnt; (void)res; return unsupported(c, "fmi3GetShiftFraction", "no clocks"); }
fmi3Status fmi3SetIntervalDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[])
{ (void)vr; (void)n; (void)iv; return unsupported(c, "fmi3SetIntervalDecimal", "no clocks"); }
fmi3Status fmi3SetIntervalFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 cnt[],
                                   const fmi3UInt64 res[])
{ (void)vr; (void)n; (void)cnt; (void)res; return unsupported(c, "fmi3SetIntervalFraction", "no clocks"); }
fmi3Status fmi3SetShiftDecimal(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[])
{ (void)vr; (void)n; (void)s; return unsupported(c, "fmi3SetShiftDecimal", "no clocks"); }
fmi3Status fmi3SetShiftFraction(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 cnt[],
                                const fmi3UInt64 res[])
{ (void)vr; (void)n; (void)cnt; (void)res; return unsupported(c, "fmi3SetShiftFraction", "no clocks"); }

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance c) { return unsupported(c, "fmi3EvaluateDiscreteStates", "no event mode"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance c, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *d,
                                    fmi3Boolean *e, fmi3Boolean *f, fmi3Float64 *g)
{ (void)a; (void)b; (void)d; (void)e; (void)f; (void)g; return unsupported(c, "fmi3UpdateDiscreteStates", "no event mode"); }

#define ME_ONLY(NAME) unsupported(c, #NAME, "co-simulation only (no model exchange)")
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance c) { return ME_ONLY(fmi3EnterContinuousTimeMode); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance c, fmi3Boolean p, fmi3Boolean *e, fmi3Boolean *t)
{ (void)p; (void)e; (void)t; return ME_ONLY(fmi3CompletedIntegratorStep); }
fmi3Status fmi3SetTime(fmi3Instance c, fmi3Float64 t) { (void)t; return ME_ONLY(fmi3SetTime); }
fmi3Status fmi3SetContinuousStates(fmi3Instance c, const fmi3Float64 x[], size_t n)
{ (void)x; (void)n; return ME_ONLY(fmi3SetContinuousStates); }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance c, fmi3Float64 d[], size_t n)
{ (void)d; (void)n; return ME_ONLY(fmi3GetContinuousStateDerivatives); }
fmi3Status fmi3GetEventIndicators(fmi3Instance c, fmi3Float64 e[], size_t n)
{ (void)e; (void)n; return ME_ONLY(fmi3GetEventIndicators); }
fmi3Status fmi3GetContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n)
{ (void)x; (void)n; return ME_ONLY(fmi3GetContinuousStates); }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance c, fmi3Float64 x[], size_t n)
{ (void)x; (void)n; return ME_ONLY(fmi3GetNominalsOfContinuousStates); }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance c, size_t *n) { (void)n; return ME_ONLY(fmi3GetNumberOfEventIndicators); }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance c, size_t *n) { (void)n; return ME_ONLY(fmi3GetNumberOfContinuousStates); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 o[],
                                    fmi3Float64 v[], size_t nv)
{ (void)vr; (void)n; (void)o; (void)v; (void)nv; return unsupported(c, "fmi3GetOutputDerivatives", "maxOutputDerivativeOrder is 0"); }

fmi3Status fmi3ActivateModelPartition(fmi3Instance c, fmi3ValueReference clk, fmi3Float64 t)
{ (void)clk; (void)t; return unsupported(c, "fmi3ActivateModelPartition", "no scheduled execution"); }
