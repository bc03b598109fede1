/* PiezoStage: the model's own state, captured whole by get/set FMU state. */
#ifndef PIEZOSTAGE_CONFIG_H
#define PIEZOSTAGE_CONFIG_H
#include <stdint.h>

#define MAX_DELAY 16

typedef struct {
    double x, v, c;           /* position [um], velocity [um/s], creep state [V] */
    double h;                 /* Bouc-Wen hysteresis state [V] */
    double u_applied;         /* amplifier voltage held during the current sample [V] */
    double u_last;            /* controller's last saturated command [V] */
    double queue[MAX_DELAY];  /* computation delay line */
    int q_head;
    double y;                 /* last measurement [um] */
    double integ, e_prev, r_prev, y_prev;   /* PID / PD memory */
    double z1, z2;            /* LADRC extended state observer */
    uint64_t rng;             /* sensor noise generator (splitmix64) */
    double spare;
    int has_spare;
    double Phi[9], Gam[3];    /* exact ZOH discretisation of the linear part over Ts / n_sub */
} ModelState;

#endif
