/* The bench's timer for the learner FMU: loads an FMI 2.0 co-simulation binary of
 * fmus/ReferenceLearner, runs REPS repetitions of a task of N samples (x_d from the
 * FMU's resources) plus GAP samples each, with a one-sample-lag stage (x[k] = x_r[k-1]),
 * and prints the wall time of every fmi2DoStep in nanoseconds, one per line.
 *   step_timer LIB GUID RESOURCE_URI N REPS GAP VR_TS VR_PERIOD VR_GAP VR_X VR_XR TS */
#include <time.h>
#include "fmi2_loader.h"

int main(int argc, char **argv) {
    if (argc != 13) { fprintf(stderr, "usage: step_timer LIB GUID RESOURCE_URI N REPS GAP VR_TS VR_PERIOD VR_GAP VR_X VR_XR TS\n"); return 2; }
    void *lib = open_fmu_binary(argv[1]);
    if (!lib) return 2;
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2FreeInstance) LOAD(fmi2SetReal) LOAD(fmi2GetReal)
    LOAD(fmi2SetInteger) LOAD(fmi2DoStep) LOAD(fmi2Terminate)
    int n = atoi(argv[4]), reps = atoi(argv[5]), gap = atoi(argv[6]);
    fmi2ValueReference vr_ts = (fmi2ValueReference)atoi(argv[7]), vr_period = (fmi2ValueReference)atoi(argv[8]);
    fmi2ValueReference vr_gap = (fmi2ValueReference)atoi(argv[9]), vr_x = (fmi2ValueReference)atoi(argv[10]);
    fmi2ValueReference vr_xr = (fmi2ValueReference)atoi(argv[11]);
    double ts = atof(argv[12]);
    fmi2CallbackFunctions cb = { logger, calloc, free, NULL, NULL };
    fmi2Component c = fmi2Instantiate("timer", fmi2CoSimulation, argv[2], argv[3], &cb, fmi2False, fmi2False);
    if (!c) return 3;
    fmi2SetupExperiment(c, fmi2False, 0, 0, fmi2False, 0);
    fmi2SetReal(c, &vr_ts, 1, &ts);
    fmi2SetInteger(c, &vr_period, 1, &n);
    fmi2SetInteger(c, &vr_gap, 1, &gap);
    if (fmi2EnterInitializationMode(c) > fmi2Warning || fmi2ExitInitializationMode(c) > fmi2Warning) return 4;
    long total = (long)reps * (n + gap);
    double x_r = 0, x = 0;
    fmi2GetReal(c, &vr_xr, 1, &x_r);
    for (long k = 0; k < total; k++) {
        fmi2SetReal(c, &vr_x, 1, &x);
        x = x_r;                          /* the stage: x[k+1] = x_r[k] */
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        int st = fmi2DoStep(c, (double)k * ts, ts, fmi2True);
        clock_gettime(CLOCK_MONOTONIC, &b);
        if (st > fmi2Warning) { fprintf(stderr, "doStep status %d at step %ld\n", st, k); return 5; }
        fmi2GetReal(c, &vr_xr, 1, &x_r);
        printf("%ld\n", (long)(b.tv_sec - a.tv_sec) * 1000000000L + (b.tv_nsec - a.tv_nsec));
    }
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
