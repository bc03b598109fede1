/* The master's inner loop in C: set inputs, doStep, get outputs, for a whole sequence.
 * Called from Python (reflearn.fmi.component) with the FMU's own function pointers, and by the
 * bench's C driver, so both loops are the same code. Returns 0, or the FMI status of the
 * failed call with *failed_at set to its sample. `steps` steps from t_k0 = k0 h: input row k is held
 * during [t_k0+k, t_k0+k+1); output row 0 is read before the first step (after initialisation, or
 * where the last call left the FMU) and row k+1 after the step from t_k0+k, so y has steps + 1 rows
 * and u max(steps, 1).
 * *progress is the number of steps done, written after each one: a parent process reads it
 * (shared memory) to say where an isolated FMU crashed or hung. */
#include <stddef.h>

typedef unsigned int vr_t;
typedef int (*set2_t)(void *, const vr_t *, size_t, const double *);
typedef int (*get2_t)(void *, const vr_t *, size_t, double *);
typedef int (*step2_t)(void *, double, double, int);
typedef int (*set3_t)(void *, const vr_t *, size_t, const double *, size_t);
typedef int (*get3_t)(void *, const vr_t *, size_t, double *, size_t);
typedef int (*step3_t)(void *, double, double, _Bool, _Bool *, _Bool *, _Bool *, double *);

#if defined(_WIN32)
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

EXPORT int run_fmi2(void *set, void *step, void *get, void *c, const vr_t *vr_in, size_t n_in,
                    const vr_t *vr_out, size_t n_out, const double *u, double *y, size_t steps, double h,
                    size_t k0, size_t *failed_at, volatile size_t *progress) {
    set2_t s = (set2_t)set; step2_t d = (step2_t)step; get2_t g = (get2_t)get;
    int st;
    if (n_in && (st = s(c, vr_in, n_in, u)) > 1) { *failed_at = 0; return st; }
    if ((st = g(c, vr_out, n_out, y)) > 1) { *failed_at = 0; return st; }
    for (size_t k = 0; k < steps; k++) {
        if (n_in && (st = s(c, vr_in, n_in, u + k * n_in)) > 1) { *failed_at = k; return st; }
        if ((st = d(c, (double)(k0 + k) * h, h, 1)) > 1) { *failed_at = k; return st; }
        if ((st = g(c, vr_out, n_out, y + (k + 1) * n_out)) > 1) { *failed_at = k + 1; return st; }
        *progress = k + 1;
    }
    return 0;
}

EXPORT int run_fmi3(void *set, void *step, void *get, void *c, const vr_t *vr_in, size_t n_in,
                    const vr_t *vr_out, size_t n_out, const double *u, double *y, size_t steps, double h,
                    size_t k0, size_t *failed_at, volatile size_t *progress) {
    set3_t s = (set3_t)set; step3_t d = (step3_t)step; get3_t g = (get3_t)get;
    int st;
    _Bool event, terminate, early;
    double last;
    if (n_in && (st = s(c, vr_in, n_in, u, n_in)) > 1) { *failed_at = 0; return st; }
    if ((st = g(c, vr_out, n_out, y, n_out)) > 1) { *failed_at = 0; return st; }
    for (size_t k = 0; k < steps; k++) {
        if (n_in && (st = s(c, vr_in, n_in, u + k * n_in, n_in)) > 1) { *failed_at = k; return st; }
        if ((st = d(c, (double)(k0 + k) * h, h, 1, &event, &terminate, &early, &last)) > 1) { *failed_at = k; return st; }
        if ((st = g(c, vr_out, n_out, y + (k + 1) * n_out, n_out)) > 1) { *failed_at = k + 1; return st; }
        *progress = k + 1;
    }
    return 0;
}
