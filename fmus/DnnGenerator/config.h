/* DnnGenerator: the model's own state, captured whole by get/set FMU state.
 * The network itself is constant data (Instance.data), read once from resources/weights.bin. */
#ifndef DNNGENERATOR_CONFIG_H
#define DNNGENERATOR_CONFIG_H
#include <stdint.h>

#define RING 16   /* power of two >= the 11 samples x_d(k-1) .. x_d(k+9) the features need */

typedef struct {
    double ring[RING];   /* the last x_d samples: x_d(j) at ring[j % RING] */
    int64_t count;       /* x_d samples pushed since initialisation */
    double first;        /* x_d(0): the output until the first prediction, and x_d(j < 0) */
} ModelState;

#endif
