/* XYStage: the model's own state, captured whole by get/set FMU state: two axes of
 * fmus/common/piezo_axis.h and the discretisation of their coupled linear part. */
#ifndef XYSTAGE_CONFIG_H
#define XYSTAGE_CONFIG_H
#include "piezo_axis.h"

typedef struct {
    PiezoAxis ax, ay;            /* X and Y: state, servo, sensor; each one's own Phi, Gam when uncoupled */
    int coupled;                 /* a coupling parameter is not 0: the axes step together with Phi6, Gam6 */
    double Phi6[36], Gam6[12];   /* exact ZOH over Ts / n_sub of z = [x, v_x, c_x, y, v_y, c_y], f = [f_x, f_y] */
} ModelState;

#endif
