/* fmi2.c: the FMI 2.0 co-simulation functions of the native plant, a thin layer over common.c.
 * The functions the plant does not support return fmi2Error with a logged reason. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"

typedef struct {
    Instance inst;               /* first: an fmi2Component is an Instance */
    fmi2CallbackFunctions cb;
} Fmi2Instance;

static const fmi2Status STATUS[5] = {fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal};

static void fmi2_log_adapter(void *inst, int status, const char *category, const char *msg)
{
    Fmi2Instance *F = inst;
    if (!F->cb.logger) return;
    if (status < ST_WARNING && !F->inst.logging_on) return;
    /* the message is the format (hosts that do not format varargs see it as it is): '%' doubled */
    char esc[4 * HP_MSG];
    size_t o = 0;
    for (const char *p = msg; *p && o + 2 < sizeof esc; p++) {
        if (*p == '%') esc[o++] = '%';
        esc[o++] = *p;
    }
    esc[o] = '\0';
    F->cb.logger(F->cb.componentEnvironment, F->inst.name, STATUS[status], category, esc);
}

#define INST ((Instance *)c)
#define CHECK_C(call) do { if (!c) return fmi2Error; } while (0)

static fmi2Status unsupported(fmi2Component c, const char *call, const char *why)
{
    CHECK_C(call);
    inst_log(INST, ST_ERROR, "%s: %s is not supported by HelixPlantNative: %s", INST->name, call, why);
    return fmi2Error;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cats[])
{
    (void)n; (void)cats;
    CHECK_C("fmi2SetDebugLogging");
    INST->logging_on = on != 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)visible;
    if (!cb || !cb->logger) return NULL;
    const char *nm = name ? name : "";
    if (type != fmi2CoSimulation) {
        cb->logger(cb->componentEnvironment, nm, fmi2Error, "logStatusError",
                   "%s: fmi2Instantiate refused: HelixPlantNative is a co-simulation FMU (fmuType = %d "
                   "is not fmi2CoSimulation)", nm, (int)type);
        return NULL;
    }
    if (!guid || strcmp(guid, HV_GUID) != 0) {
        cb->logger(cb->componentEnvironment, nm, fmi2Error, "logStatusError",
                   "%s: fmi2Instantiate refused: GUID %s is not this FMU's %s", nm, guid ? guid : "(null)",
                   HV_GUID);
        return NULL;
    }
    Fmi2Instance *F = calloc(1, sizeof *F);
    if (!F || !(F->inst.name = malloc(strlen(nm) + 1))) {
        free(F);
        cb->logger(cb->componentEnvironment, nm, fmi2Error, "logStatusError", "%s: out of memory", nm);
        return NULL;
    }
    strcpy(F->inst.name, nm);
    F->cb = *cb;
    F->inst.log = fmi2_log_adapter;
    F->inst.logging_on = logging != 0;
    inst_init_values(&F->inst);
    if (resources && (F->inst.resources = malloc(strlen(resources) + 1))) strcpy(F->inst.resources, resources);
    inst_apply_packaged_starts(&F->inst, F->inst.resources);
    return F;
}

void fmi2FreeInstance(fmi2Component c)
{
    if (!c) return;
    model_free(INST);
    free(INST->name);
    free(INST->resources);
    free(c);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stop_defined, fmi2Real stop)
{
    (void)tol_defined; (void)tol;
    CHECK_C("fmi2SetupExperiment");
    return STATUS[inst_setup_experiment(INST, start, stop_defined, stop)];
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { CHECK_C(""); return STATUS[inst_enter_init(INST)]; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { CHECK_C(""); return STATUS[inst_exit_init(INST)]; }
fmi2Status fmi2Terminate(fmi2Component c) { CHECK_C(""); return STATUS[inst_terminate(INST)]; }
fmi2Status fmi2Reset(fmi2Component c) { CHECK_C(""); inst_reset(INST); return fmi2OK; }

/* ------------------------------------------------------------------ values */
#define GETTER(NAME, CTYPE, TYPE, EXPR)                                                        \
    fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, CTYPE value[])   \
    {                                                                                          \
        CHECK_C(#NAME);                                                                        \
        int worst = ST_OK;                                                                     \
        if (n && (!vr || !value)) return STATUS[inst_refuse(INST, #NAME, 0, "NULL arrays")];   \
        inst_before_get(INST);                                                                 \
        for (size_t j = 0; j < n; j++) {                                                       \
            if (inst_check_vr(INST, #NAME, vr[j], TYPE) != ST_OK) { worst = ST_ERROR; continue; } \
            value[j] = EXPR;                                                                   \
        }                                                                                      \
        return STATUS[worst];                                                                  \
    }

GETTER(fmi2GetReal, fmi2Real, HV_REAL, INST->st.r[vr[j]])
GETTER(fmi2GetInteger, fmi2Integer, HV_INTEGER, INST->st.i[vr[j]])
GETTER(fmi2GetBoolean, fmi2Boolean, HV_BOOLEAN, INST->st.i[vr[j]] ? fmi2True : fmi2False)
GETTER(fmi2GetString, fmi2String, HV_STRING, INST->st.s[vr[j]])

#define SETTER(NAME, CTYPE, TYPE, R, I, S)                                                     \
    fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, const CTYPE value[]) \
    {                                                                                          \
        CHECK_C(#NAME);                                                                        \
        int worst = ST_OK;                                                                     \
        if (n && (!vr || !value)) return STATUS[inst_refuse(INST, #NAME, 0, "NULL arrays")];   \
        for (size_t j = 0; j < n; j++)                                                         \
            if (inst_set_value(INST, #NAME, vr[j], TYPE, R, I, S) != ST_OK) worst = ST_ERROR;  \
        return STATUS[worst];                                                                  \
    }

SETTER(fmi2SetReal, fmi2Real, HV_REAL, value[j], 0, NULL)
SETTER(fmi2SetInteger, fmi2Integer, HV_INTEGER, 0.0, value[j], NULL)
SETTER(fmi2SetBoolean, fmi2Boolean, HV_BOOLEAN, 0.0, value[j] != fmi2False, NULL)
SETTER(fmi2SetString, fmi2String, HV_STRING, 0.0, 0, value[j])

/* ------------------------------------------------------------------ FMU state */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CHECK_C("fmi2GetFMUstate");
    if (!state) return STATUS[inst_refuse(INST, "fmi2GetFMUstate", 0, "NULL state pointer")];
    inst_state *s = *state ? (inst_state *)*state : malloc(sizeof *s);
    if (!s) return STATUS[inst_refuse(INST, "fmi2GetFMUstate", 0, "out of memory")];
    *s = INST->st;
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    CHECK_C("fmi2SetFMUstate");
    if (!state) return STATUS[inst_refuse(INST, "fmi2SetFMUstate", 0, "NULL state")];
    return STATUS[inst_set_state(INST, (const inst_state *)state)];
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CHECK_C("fmi2FreeFMUstate");
    if (state) { free(*state); *state = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    (void)state;
    CHECK_C("fmi2SerializedFMUstateSize");
    if (!size) return fmi2Error;
    *size = inst_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size)
{
    CHECK_C("fmi2SerializeFMUstate");
    if (!state || !bytes || size < inst_serialized_size())
        return STATUS[inst_refuse(INST, "fmi2SerializeFMUstate", 0, "expected a state and %zu bytes, "
                                  "got %zu", inst_serialized_size(), size)];
    inst_serialize((const inst_state *)state, (unsigned char *)bytes);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state)
{
    CHECK_C("fmi2DeSerializeFMUstate");
    if (!state) return fmi2Error;
    inst_state *s = malloc(sizeof *s);
    if (!s) return fmi2Error;
    if (inst_deserialize(INST, (const unsigned char *)bytes, size, s) != ST_OK) { free(s); return fmi2Error; }
    *state = s;
    return fmi2OK;
}

/* ------------------------------------------------------------------ stepping */
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    (void)no_prior;
    CHECK_C("fmi2DoStep");
    return STATUS[inst_do_step(INST, t, h)];
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return unsupported(c, "fmi2CancelStep", "fmi2DoStep never returns fmi2Pending");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[],
                                        fmi2Real dz[])
{
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    return unsupported(c, "fmi2GetDirectionalDerivative", "the sensitivities are the tan{k}_* variables "
                       "(units/TANGENTS.md)");
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)n; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives", "canInterpolateInputs is false (the magnet "
                       "moves with its velocity inputs)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)n; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives", "maxOutputDerivativeOrder is 0");
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStatus", "no asynchronous step");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetRealStatus", "no asynchronous step");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetIntegerStatus", "no asynchronous step");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetBooleanStatus", "no asynchronous step");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStringStatus", "no asynchronous step");
}
