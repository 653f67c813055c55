/* A minimal FMI 3.0 co-simulation host (see fmi2host.c): dlopen, fmi3InstantiateCoSimulation
 * with the resources path, initialise, step, terminate, free, dlclose, return 0.
 *
 * usage: fmi3host UNZIPDIR MODEL_ID INSTANTIATION_TOKEN STEPS H OUT_VRS
 * Prints one line "t v1 v2 ..." per step (%.17g) and "status <call> <code>" for any call that does
 * not return fmi3OK; exits 0 after a complete run, 2 on usage errors, 3 when a call failed. */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    fprintf(stderr, "%d %s: %s\n", (int)status, category ? category : "", message ? message : "");
}

#define LOAD(name)                                                                           \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                                      \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 2; }

#define CALL(expr, what)                                                                     \
    do {                                                                                     \
        fmi3Status st_ = (expr);                                                             \
        if (st_ != fmi3OK) { printf("status %s %d\n", what, (int)st_); failed = 1; }          \
        if (st_ > fmi3Warning) goto done;                                                    \
    } while (0)

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s UNZIPDIR MODEL_ID TOKEN STEPS H OUT_VRS\n", argv[0]);
        return 2;
    }
    const char *dir = argv[1], *model = argv[2], *token = argv[3];
    int steps = atoi(argv[4]);
    double h = atof(argv[5]);
    fmi3ValueReference out[256];
    size_t nout = 0;
    char *vrs = strdup(argv[6]);
    for (char *tok = strtok(vrs, ","); tok && nout < 256; tok = strtok(NULL, ",")) out[nout++] = (fmi3ValueReference)strtoul(tok, NULL, 10);
    free(vrs);

    char path[4096], res[4096];
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", dir, model);
    snprintf(res, sizeof res, "%s/resources/", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen %s: %s\n", path, dlerror()); return 2; }
    LOAD(fmi3InstantiateCoSimulation) LOAD(fmi3EnterInitializationMode) LOAD(fmi3ExitInitializationMode)
    LOAD(fmi3DoStep) LOAD(fmi3GetFloat64) LOAD(fmi3Terminate) LOAD(fmi3FreeInstance)

    int failed = 0;
    fmi3Instance c = fmi3InstantiateCoSimulation("host", token, res, fmi3False, fmi3False, fmi3False, fmi3False,
                                                 NULL, 0, NULL, logger, NULL);
    if (!c) { printf("status fmi3InstantiateCoSimulation null\n"); dlclose(lib); return 3; }
    CALL(fmi3EnterInitializationMode(c, fmi3False, 0.0, 0.0, fmi3False, 0.0), "fmi3EnterInitializationMode");
    CALL(fmi3ExitInitializationMode(c), "fmi3ExitInitializationMode");
    fmi3Float64 vals[256];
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
