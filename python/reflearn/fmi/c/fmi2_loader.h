/* What the bench's C programs (driver.c, step_timer.c) share: an FMI 2.0 binary opened with
 * dlopen, its functions looked up by LOAD(name) inside main (exit status 2 when one is missing),
 * and a logger that prints the FMU's messages to stderr. */
#ifndef REFLEARN_FMI2_LOADER_H
#define REFLEARN_FMI2_LOADER_H
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment e, fmi2String n, fmi2Status s, fmi2String c, fmi2String m, ...) {
    (void)e; (void)c; fprintf(stderr, "%s [%d]: %s\n", n, s, m);
}

#define LOAD(name) name##TYPE *name = (name##TYPE *)dlsym(lib, #name); if (!name) { fprintf(stderr, "no %s\n", #name); return 2; }

/* the binary at `path`, or NULL with dlerror() printed */
static void *open_fmu_binary(const char *path) {
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) fprintf(stderr, "%s\n", dlerror());
    return lib;
}
#endif
