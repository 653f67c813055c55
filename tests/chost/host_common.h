/* What fmi2host.c and fmi3host.c share: the command line (UNZIPDIR MODEL_ID TOKEN STEPS H
 * OUT_VRS), loading the FMU's library and its symbols. */
#ifndef HOST_COMMON_H
#define HOST_COMMON_H

#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_VRS 256

typedef struct {
    const char *dir, *model, *token;
    int steps;
    double h;
    unsigned int out[MAX_VRS];
    size_t nout;
} host_args;

/* Parse argv; 0 on success, 2 (the usage exit code) after printing the usage. */
static int parse_args(int argc, char **argv, host_args *a)
{
    if (argc < 7) {
        fprintf(stderr, "usage: %s UNZIPDIR MODEL_ID TOKEN STEPS H OUT_VRS [VR=VALUE ...]\n", argv[0]);
        return 2;
    }
    a->dir = argv[1];
    a->model = argv[2];
    a->token = argv[3];
    a->steps = atoi(argv[4]);
    a->h = atof(argv[5]);
    a->nout = 0;
    char *vrs = strdup(argv[6]);
    for (char *tok = strtok(vrs, ","); tok && a->nout < MAX_VRS; tok = strtok(NULL, ","))
        a->out[a->nout++] = (unsigned int)strtoul(tok, NULL, 10);
    free(vrs);
    return 0;
}

/* dlopen DIR/binaries/PLATFORM/MODEL.so; NULL (reason printed) on failure. */
static void *open_fmu(const host_args *a, const char *platform)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", a->dir, platform, a->model);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
    return lib;
}

#define LOAD(name)                                                                           \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                                      \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 2; }

#endif
