/* A minimal FMI 2.0 co-simulation host, the way a non-Python tool loads an FMU: dlopen the
 * binary, instantiate with the resources URI, set start values, initialise, step, terminate,
 * free, dlclose, return 0.  Used by tests/test_chost.py.
 *
 * usage: fmi2host UNZIPDIR MODEL_ID GUID STEPS H OUT_VRS [VR=VALUE ...]
 *   OUT_VRS: comma-separated value references of Real outputs printed after every step.
 * Prints one line "t v1 v2 ..." per step (%.17g), and "status <call> <code>" for any call that
 * does not return fmi2OK; exits 0 after a complete run, 2 on usage errors, 3 when a call failed. */
#include <stdarg.h>

#include "fmi2Functions.h"
#include "host_common.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, message);
    fprintf(stderr, "[%s] %d %s: ", name ? name : "", (int)status, category ? category : "");
    vfprintf(stderr, message, ap);
    fputc('\n', stderr);
    va_end(ap);
}

#define CALL(expr, what)                                                                     \
    do {                                                                                     \
        fmi2Status st_ = (expr);                                                             \
        if (st_ != fmi2OK) { printf("status %s %d\n", what, (int)st_); failed = 1; }          \
        if (st_ > fmi2Warning) goto done;                                                    \
    } while (0)

int main(int argc, char **argv)
{
    host_args a;
    if (parse_args(argc, argv, &a)) return 2;
    const char *guid = a.token;
    int steps = a.steps;
    double h = a.h;
    const fmi2ValueReference *out = a.out;
    size_t nout = a.nout;
    char uri[4096];
    snprintf(uri, sizeof uri, "file://%s/resources", a.dir);
    void *lib = open_fmu(&a, "linux64");
    if (!lib) return 2;
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2DoStep) LOAD(fmi2GetReal) LOAD(fmi2SetReal)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)

    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    int failed = 0;
    fmi2Boolean logging_on = getenv("FMI2HOST_LOGGING") ? fmi2True : fmi2False;
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, guid, uri, &cb, fmi2False, logging_on);
    if (!c) { printf("status fmi2Instantiate null\n"); dlclose(lib); return 3; }
    CALL(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment");
    CALL(fmi2EnterInitializationMode(c), "fmi2EnterInitializationMode");
    for (int i = 7; i < argc; i++) {
        fmi2ValueReference vr = (fmi2ValueReference)strtoul(argv[i], NULL, 10);
        const char *eq = strchr(argv[i], '=');
        if (!eq) { fprintf(stderr, "bad start value %s\n", argv[i]); return 2; }
        fmi2Real v = atof(eq + 1);
        CALL(fmi2SetReal(c, &vr, 1, &v), "fmi2SetReal");
    }
    CALL(fmi2ExitInitializationMode(c), "fmi2ExitInitializationMode");
    fmi2Real vals[MAX_VRS];
    for (int k = 0; k < steps; k++) {
        double t = k * h;
        CALL(fmi2DoStep(c, t, h, fmi2True), "fmi2DoStep");
        CALL(fmi2GetReal(c, out, nout, vals), "fmi2GetReal");
        printf("%.17g", (k + 1) * h);
        for (size_t i = 0; i < nout; i++) printf(" %.17g", vals[i]);
        printf("\n");
    }
    CALL(fmi2Terminate(c), "fmi2Terminate");
done:
    if (getenv("FMI2HOST_NO_FREE") == NULL) fmi2FreeInstance(c);
    fflush(stdout);
    if (getenv("FMI2HOST_NO_DLCLOSE") == NULL) dlclose(lib);
    return failed ? 3 : 0;
}
