/* A minimal FMI 3.0 co-simulation host (see fmi2host.c): dlopen, fmi3InstantiateCoSimulation
 * with the resources path, initialise, step, terminate, free, dlclose, return 0.
 *
 * usage: fmi3host UNZIPDIR MODEL_ID INSTANTIATION_TOKEN STEPS H OUT_VRS
 * Prints one line "t v1 v2 ..." per step (%.17g) and "status <call> <code>" for any call that does
 * not return fmi3OK; exits 0 after a complete run, 2 on usage errors, 3 when a call failed. */
#include "fmi3Functions.h"
#include "host_common.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "%d %s: %s\n", (int)status, category ? category : "", message ? message : "");
}

#define CALL(expr, what)                                                                     \
    do {                                                                                     \
        fmi3Status st_ = (expr);                                                             \
        if (st_ != fmi3OK) { printf("status %s %d\n", what, (int)st_); failed = 1; }          \
        if (st_ > fmi3Warning) goto done;                                                    \
    } while (0)

int main(int argc, char **argv)
{
    host_args a;
    if (parse_args(argc, argv, &a)) return 2;
    const char *token = a.token;
    int steps = a.steps;
    double h = a.h;
    const fmi3ValueReference *out = a.out;
    size_t nout = a.nout;
    char res[4096];
    snprintf(res, sizeof res, "%s/resources/", a.dir);
    void *lib = open_fmu(&a, "x86_64-linux");
    if (!lib) return 2;
    LOAD(fmi3InstantiateCoSimulation) LOAD(fmi3EnterInitializationMode) LOAD(fmi3ExitInitializationMode)
    LOAD(fmi3DoStep) LOAD(fmi3GetFloat64) LOAD(fmi3Terminate) LOAD(fmi3FreeInstance)

    int failed = 0;
    fmi3Instance c = fmi3InstantiateCoSimulation("host", token, res, fmi3False, fmi3False, fmi3False, fmi3False,
                                                 NULL, 0, NULL, logger, NULL);
    if (!c) { printf("status fmi3InstantiateCoSimulation null\n"); dlclose(lib); return 3; }
    CALL(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "fmi3EnterInitializationMode");
    CALL(fmi3ExitInitializationMode(c), "fmi3ExitInitializationMode");
    fmi3Float64 vals[MAX_VRS];
    for (int k = 0; k < steps; k++) {
        fmi3Boolean event = fmi3False, terminate = fmi3False, early = fmi3False;
        fmi3Float64 last = 0.0;
        CALL(fmi3DoStep(c, k * h, h, fmi3True, &event, &terminate, &early, &last), "fmi3DoStep");
        CALL(fmi3GetFloat64(c, out, nout, vals, nout), "fmi3GetFloat64");
        printf("%.17g", (k + 1) * h);
        for (size_t i = 0; i < nout; i++) printf(" %.17g", vals[i]);
        printf("\n");
    }
    CALL(fmi3Terminate(c), "fmi3Terminate");
done:
    fmi3FreeInstance(c);
    fflush(stdout);
    dlclose(lib);
    return failed ? 3 : 0;
}
