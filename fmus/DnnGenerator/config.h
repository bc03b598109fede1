/* DnnGenerator: the model's own state, captured whole by get/set FMU state.
 * The network itself is constant data (Instance.data), read once from resources/weights.bin. */
#ifndef DNNGENERATOR_CONFIG_H
#define DNNGENERATOR_CONFIG_H
#include <stdint.h>

/* A power of two holding x_d(k - the longest lag) .. x_d(k+9): lags up to RING - 16 samples (the tasks
 * family's 50 ms at 100 kHz); 64 KiB of state, which get/set FMU state copy whole. */
#define RING 8192

typedef struct {
    double ring[RING];   /* the last x_d samples: x_d(j) at ring[j % RING] */
    int64_t count;       /* x_d samples pushed since initialisation */
    double first;        /* x_d(0): the output until the first prediction, and x_d(j < 0) */
} ModelState;

#endif
