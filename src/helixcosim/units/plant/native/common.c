/* common.c: the generic part of the FMI layer, shared by fmi2.c and fmi3.c: the value store
 * (get/set by value reference with the type, causality and phase checks), the co-simulation
 * lifecycle, refusals with their reasons, FMU state copy and serialisation.  It knows the model
 * only through model_check / model_setup / model_build / model_step (instance.h). */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "instance.h"

#define STATE_MAGIC "HPNATIVE"
#define STATE_VERSION 1u
/* relative tolerance of the communication point's continuity check (as the pythonfmu slave) */
#define TIME_RTOL 1e-9

static const char *TYPE_NAMES[4] = {"Real", "Integer", "Boolean", "String"};
static const char *CAUS_NAMES[4] = {"parameter", "input", "output", "local"};

const char *inst_phase_name(int phase)
{
    static const char *names[4] = {"instantiated", "initialisation mode", "initialised", "terminated"};
    return phase >= 0 && phase < 4 ? names[phase] : "unknown";
}

const char *py_repr(double v, char *buf)
{
    if (isnan(v)) return strcpy(buf, "nan");
    if (isinf(v)) return strcpy(buf, v > 0 ? "inf" : "-inf");
    if (v == 0.0) return strcpy(buf, signbit(v) ? "-0.0" : "0.0");
    char tmp[40], digits[24];
    int p, e = 0, nd = 0;
    for (p = 1; p <= 17; p++) {
        snprintf(tmp, sizeof tmp, "%.*e", p - 1, v);
        if (strtod(tmp, NULL) == v) break;
    }
    for (const char *c = tmp; *c && *c != 'e'; c++) if (*c >= '0' && *c <= '9') digits[nd++] = *c;
    digits[nd] = '\0';
    e = atoi(strchr(tmp, 'e') + 1);
    while (nd > 1 && digits[nd - 1] == '0') digits[--nd] = '\0';
    char *o = buf;
    if (v < 0) *o++ = '-';
    if (e < -4 || e >= 16) {  /* Python's repr: scientific notation outside 1e-4 <= |v| < 1e16 */
        *o++ = digits[0];
        if (nd > 1) { *o++ = '.'; memcpy(o, digits + 1, nd - 1); o += nd - 1; }
        sprintf(o, "e%c%02d", e < 0 ? '-' : '+', abs(e));
    } else if (e < 0) {
        *o++ = '0'; *o++ = '.';
        for (int j = 0; j < -e - 1; j++) *o++ = '0';
        memcpy(o, digits, nd); o += nd;
        *o = '\0';
    } else {
        for (int j = 0; j <= e; j++) *o++ = j < nd ? digits[j] : '0';
        *o++ = '.';
        if (nd > e + 1) { memcpy(o, digits + e + 1, nd - e - 1); o += nd - e - 1; }
        else *o++ = '0';
        *o = '\0';
    }
    return buf;
}

void inst_log(Instance *I, int status, const char *fmt, ...)
{
    char msg[2 * HP_MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (I->log) I->log(I, status, status >= ST_ERROR ? "logStatusError" : "logAll", msg);
}

int inst_refuse(Instance *I, const char *call, int mark_failed, const char *fmt, ...)
{
    char reason[HP_MSG];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(reason, sizeof reason, fmt, ap);
    va_end(ap);
    inst_log(I, ST_ERROR, "%s: %s refused in state '%s': %s", I->name, call,
             inst_phase_name(I->st.phase), reason);
    if (mark_failed && !I->st.failed && I->st.phase != PH_TERMINATED) {
        I->st.failed = 1;
        snprintf(I->st.failed_msg, HP_MSG, "%s refused in state '%s': %s", call,
                 inst_phase_name(I->st.phase), reason);
    }
    return ST_ERROR;
}

void inst_init_values(Instance *I)
{
    memset(&I->st, 0, sizeof I->st);
    for (int vr = 0; vr < HV_NV; vr++) {
        I->st.r[vr] = HV_VARS[vr].start_r;
        I->st.i[vr] = HV_VARS[vr].start_i;
        snprintf(I->st.s[vr], HV_STRLEN, "%s", HV_VARS[vr].start_s);
    }
    I->st.phase = PH_INSTANTIATED;
    I->st.preview = -1;
}

int inst_check_vr(Instance *I, const char *call, uint32_t vr, int type)
{
    if (vr >= HV_NV)
        return inst_refuse(I, call, 1, "value reference %u is not a variable of HelixPlantNative (its "
                           "value references are 0..%d)", vr, HV_NV - 1);
    if (HV_VARS[vr].type != type)
        return inst_refuse(I, call, 1, "value reference %u is %s, a%s %s variable, not %s (use "
                           "Get%s/Set%s)", vr, HV_VARS[vr].name,
                           HV_VARS[vr].type == HV_INTEGER ? "n" : "", TYPE_NAMES[HV_VARS[vr].type],
                           TYPE_NAMES[type], TYPE_NAMES[HV_VARS[vr].type], TYPE_NAMES[HV_VARS[vr].type]);
    return ST_OK;
}

static void value_text(int type, double r, int32_t i, const char *s, char *buf, size_t n)
{
    char b[32];
    if (type == HV_REAL) snprintf(buf, n, "%s", py_repr(r, b));
    else if (type == HV_INTEGER) snprintf(buf, n, "%d", (int)i);
    else if (type == HV_BOOLEAN) snprintf(buf, n, "%s", i ? "True" : "False");
    else snprintf(buf, n, "'%s'", s ? s : "");
}

int inst_set_value(Instance *I, const char *call, uint32_t vr, int type, double r, int32_t i,
                   const char *s)
{
    char val[HP_MSG / 2];
    if (inst_check_vr(I, call, vr, type) != ST_OK) return ST_ERROR;
    const hv_var *v = &HV_VARS[vr];
    value_text(type, r, i, s, val, sizeof val);
    if (v->causality != HV_PARAMETER && v->causality != HV_INPUT)
        return inst_refuse(I, call, 1, "%s is a%s %s and cannot be set (attempted %s)", v->name,
                           v->causality == HV_OUTPUT ? "n" : "", CAUS_NAMES[v->causality], val);
    if (I->st.phase == PH_TERMINATED)
        return inst_refuse(I, call, 1, "%s = %s cannot be set after Terminate; expected a state "
                           "before Terminate (Reset starts again)", v->name, val);
    if (I->st.failed)
        return inst_refuse(I, call, 0, "%s = %s not set after an earlier failure: %s (Reset starts "
                           "again)", v->name, val, I->st.failed_msg);
    if (I->st.phase == PH_INITIALISED && v->causality == HV_PARAMETER && v->fixed)
        return inst_refuse(I, call, 1, "%s is a fixed parameter, settable only before "
                           "ExitInitializationMode (attempted %s)", v->name, val);
    if (type == HV_STRING) {
        if (!s) return inst_refuse(I, call, 1, "%s: a NULL string", v->name);
        if (strlen(s) >= HV_STRLEN)
            return inst_refuse(I, call, 1, "%s = '%s' is longer than %d bytes", v->name, s, HV_STRLEN - 1);
        strcpy(I->st.s[vr], s);
    } else if (type == HV_REAL) {
        I->st.r[vr] = r;
    } else {
        I->st.i[vr] = type == HV_BOOLEAN ? (i != 0) : i;
    }
    if (I->st.phase == PH_INIT_MODE) I->st.preview = -1;
    return ST_OK;
}

/* in initialisation mode the outputs are computed from the values set so far (preview) */
int inst_before_get(Instance *I)
{
    if (I->st.phase == PH_INIT_MODE && I->st.preview < 0) {
        char msg[HP_MSG];
        I->st.preview = model_check(I, msg, sizeof msg) == 0 && model_setup(I, msg, sizeof msg) == ST_OK;
    }
    return ST_OK;
}

int inst_setup_experiment(Instance *I, double start, int has_stop, double stop)
{
    const char *call = "SetupExperiment";
    char b1[32], b2[32];
    if (I->st.failed) return inst_refuse(I, call, 0, "not done after an earlier failure: %s", I->st.failed_msg);
    if (I->st.phase != PH_INSTANTIATED) return inst_refuse(I, call, 1, "expected it before EnterInitializationMode");
    if (!isfinite(start)) return inst_refuse(I, call, 1, "startTime = %s is not finite", py_repr(start, b1));
    if (has_stop && !(stop >= start))
        return inst_refuse(I, call, 1, "stopTime = %s is before startTime = %s", py_repr(stop, b1),
                           py_repr(start, b2));
    I->st.has_t = 1;
    I->st.t_next = start;
    return ST_OK;
}

int inst_enter_init(Instance *I)
{
    const char *call = "EnterInitializationMode";
    if (I->st.failed) return inst_refuse(I, call, 0, "not done after an earlier failure: %s", I->st.failed_msg);
    if (I->st.phase != PH_INSTANTIATED) return inst_refuse(I, call, 1, "expected it once, after Instantiate");
    I->st.phase = PH_INIT_MODE;
    I->st.preview = -1;
    return ST_OK;
}

int inst_exit_init(Instance *I)
{
    const char *call = "ExitInitializationMode";
    char msg[HP_MSG];
    if (I->st.failed) return inst_refuse(I, call, 0, "not done after an earlier failure: %s", I->st.failed_msg);
    if (I->st.phase != PH_INIT_MODE) return inst_refuse(I, call, 1, "expected it after EnterInitializationMode");
    if (I->st.preview != 1) {
        int bad = model_check(I, msg, sizeof msg);
        if (bad) {
            char full[HP_MSG + 32];
            snprintf(full, sizeof full, "FmuInputError: %s", msg);
            snprintf(msg, sizeof msg, "%s", full);
        }
        if (bad || model_setup(I, msg, sizeof msg) != ST_OK) {
            I->st.failed = 1;
            snprintf(I->st.failed_msg, HP_MSG, "%s", msg);
            inst_log(I, ST_ERROR, "%s: initialisation refused: %s", I->name, msg);
            return ST_ERROR;
        }
    }
    I->st.initialized = 1;
    I->st.phase = PH_INITIALISED;
    return ST_OK;
}

int inst_do_step(Instance *I, double t, double h)
{
    char b1[32], b2[32], b3[32], msg[HP_MSG];
    if (I->st.failed) {
        inst_log(I, ST_ERROR, "%s: DoStep at t=%s s refused after an earlier failure: %s", I->name,
                 py_repr(t, b1), I->st.failed_msg);
        return ST_ERROR;
    }
    if (I->st.phase != PH_INITIALISED)
        return inst_refuse(I, "DoStep", 0, "t=%s s, h=%s s: expected it after ExitInitializationMode "
                           "and before Terminate", py_repr(t, b1), py_repr(h, b2));
    if (!(h > 0.0 && isfinite(h)))
        return inst_refuse(I, "DoStep", 0, "communicationStepSize = %s s is not a positive finite number",
                           py_repr(h, b1));
    if (!isfinite(t))
        return inst_refuse(I, "DoStep", 0, "currentCommunicationPoint = %s s is not finite", py_repr(t, b1));
    if (I->st.has_t) {
        double tol = TIME_RTOL * fmax(fmax(fabs(I->st.t_next), fabs(t)), fmax(h, I->st.h_last));
        if (fabs(t - I->st.t_next) > tol)
            return inst_refuse(I, "DoStep", 0, "currentCommunicationPoint = %s s is %s the end of the "
                               "previous step (%s s; the start time if none): expected the communication "
                               "point to continue from there (going back needs SetFMUstate)",
                               py_repr(t, b1), t < I->st.t_next ? "before" : "after", py_repr(I->st.t_next, b2));
    }
    if (model_step(I, t, h, msg, sizeof msg) != ST_OK) {
        I->st.failed = 1;
        snprintf(I->st.failed_msg, HP_MSG, "%s", msg);
        inst_log(I, ST_ERROR, "%s: step at t=%s s (h=%s s) failed: %s", I->name, py_repr(t, b1),
                 py_repr(h, b3), msg);
        return ST_DISCARD;
    }
    I->st.has_t = 1;
    I->st.t_next = t + h;
    I->st.h_last = h;
    return ST_OK;
}

int inst_terminate(Instance *I)
{
    if (I->st.phase == PH_TERMINATED) return inst_refuse(I, "Terminate", 1, "it was already called");
    if (I->st.phase != PH_INITIALISED && !I->st.failed)
        return inst_refuse(I, "Terminate", 1, "before initialisation has ended there is nothing to "
                           "terminate (FreeInstance or Reset)");
    I->st.phase = PH_TERMINATED;
    return ST_OK;
}

void inst_reset(Instance *I)
{
    model_free(I);
    inst_init_values(I);
    inst_apply_packaged_starts(I, I->resources);
}

/* whether the model built from the parameters in params equals the one built from saved's */
static int same_parameters(const Instance *I, const inst_state *saved)
{
    if (!I->model.built) return 0;
    for (int vr = 0; vr < HV_NV; vr++) {
        if (HV_VARS[vr].causality != HV_PARAMETER) continue;
        int t = HV_VARS[vr].type;
        if (t == HV_REAL && memcmp(&I->model.params_r[vr], &saved->r[vr], sizeof(double)) != 0) return 0;
        if ((t == HV_INTEGER || t == HV_BOOLEAN) && I->model.params_i[vr] != saved->i[vr]) return 0;
        if (t == HV_STRING && strcmp(I->model.params_s[vr], saved->s[vr]) != 0) return 0;
    }
    return 1;
}

/* restore a saved state; what its parameters build is rebuilt when they differ from the model's */
int inst_set_state(Instance *I, const inst_state *saved)
{
    if ((saved->initialized || saved->preview == 1) && !same_parameters(I, saved)) {
        inst_state cur = I->st;
        char msg[HP_MSG];
        memcpy(I->st.r, saved->r, sizeof saved->r);
        memcpy(I->st.i, saved->i, sizeof saved->i);
        memcpy(I->st.s, saved->s, sizeof saved->s);
        if (model_build(I, msg, sizeof msg) != ST_OK) {
            I->st = cur;
            return inst_refuse(I, "SetFMUstate", 1, "the saved parameters cannot be set up here: %s", msg);
        }
    }
    I->st = *saved;
    return ST_OK;
}

size_t inst_serialized_size(void) { return 8 + 4 + 4 + sizeof(inst_state); }

void inst_serialize(const inst_state *s, unsigned char *out)
{
    uint32_t version = STATE_VERSION, size = (uint32_t)sizeof(inst_state);
    memcpy(out, STATE_MAGIC, 8);
    memcpy(out + 8, &version, 4);
    memcpy(out + 12, &size, 4);
    memcpy(out + 16, s, sizeof *s);
}

int inst_deserialize(Instance *I, const unsigned char *bytes, size_t n, inst_state *out)
{
    uint32_t version, size;
    if (!bytes || n != inst_serialized_size() || memcmp(bytes, STATE_MAGIC, 8) != 0)
        return inst_refuse(I, "DeSerializeFMUstate", 0, "%zu bytes are not a serialised state of "
                           "HelixPlantNative (expected %zu bytes starting with %s)", n,
                           inst_serialized_size(), STATE_MAGIC);
    memcpy(&version, bytes + 8, 4);
    memcpy(&size, bytes + 12, 4);
    if (version != STATE_VERSION || size != sizeof(inst_state))
        return inst_refuse(I, "DeSerializeFMUstate", 0, "the state has version %u and size %u; this "
                           "build has version %u and size %zu", version, size, STATE_VERSION, sizeof(inst_state));
    memcpy(out, bytes + 16, sizeof *out);
    return ST_OK;
}
