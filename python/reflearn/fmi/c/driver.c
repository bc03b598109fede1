/* The bench's floor: a C program that loads an FMI 2.0 co-simulation binary and steps it
 * through a sine with the master's own loop (stepper.c), timing each repeat.
 *   driver LIB.so GUID STEPS REPEAT H VR_IN VR_OUT  ->  one line of seconds per repeat */
#include <math.h>
#include <time.h>
#include "fmi2_loader.h"
#include "stepper.c"

int main(int argc, char **argv) {
    if (argc != 8) { fprintf(stderr, "usage: driver LIB GUID STEPS REPEAT H VR_IN VR_OUT\n"); return 2; }
    void *lib = open_fmu_binary(argv[1]);
    if (!lib) return 2;
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2Reset) LOAD(fmi2FreeInstance)
    LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
    size_t n = (size_t)atol(argv[3]);
    int repeat = atoi(argv[4]);
    double h = atof(argv[5]);
    vr_t vr_in = (vr_t)atoi(argv[6]), vr_out = (vr_t)atoi(argv[7]);
    double *u = malloc(n * sizeof(double)), *y = malloc(n * sizeof(double));
    for (size_t k = 0; k < n; k++) u[k] = 30.0 + 20.0 * sin(2 * 3.141592653589793 * 5.0 * (double)k * h);
    fmi2CallbackFunctions cb = { logger, calloc, free, NULL, NULL };
    fmi2Component c = fmi2Instantiate("bench", fmi2CoSimulation, argv[2], "", &cb, fmi2False, fmi2False);
    if (!c) return 3;
    for (int r = 0; r < repeat; r++) {
        fmi2Reset(c);
        fmi2SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0);
        fmi2EnterInitializationMode(c);
        fmi2ExitInitializationMode(c);
        struct timespec a, b;
        size_t failed = 0, progress = 0;
        clock_gettime(CLOCK_MONOTONIC, &a);
        int st = run_fmi2((void *)fmi2SetReal, (void *)fmi2DoStep, (void *)fmi2GetReal, c, &vr_in, 1, &vr_out, 1,
                          u, y, n - 1, h, 0, &failed, &progress);
        clock_gettime(CLOCK_MONOTONIC, &b);
        if (st) { fprintf(stderr, "status %d at sample %zu\n", st, failed); return 4; }
        printf("%.9f\n", (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec));
    }
    fmi2FreeInstance(c);
    return 0;
}
