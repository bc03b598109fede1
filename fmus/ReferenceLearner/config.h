/* ReferenceLearner: the model's scalar state, captured whole by get/set FMU state.
 * The arrays sized by `period` (x_d, x_init, the two command buffers, the RBFNN weights
 * and activations, the error and the filter buffer) live in one block at Instance.data;
 * MODEL_HOOKS makes fmus/common save and restore that block with the FMU state. */
#ifndef REFERENCELEARNER_CONFIG_H
#define REFERENCELEARNER_CONFIG_H
#include <stdint.h>

#define MODEL_HOOKS 1
#define MAX_PATIENCE 64

typedef struct {
    int ready;               /* parameters checked, tables read, buffers allocated */
    int method;              /* 0 RBFNN, 1 ILC on x_r, 2 ILC on u_ff */
    int nodes;               /* RBFNN nodes per point (0 for ILC) */
    int input_mode;          /* 1: x_d comes from the input (no x_d table) */
    int has_init_table;      /* resources/x_init.csv was read */
    int64_t N, gap, P, lead; /* samples per repetition, gap, filter padding (0: no filter), ILC lead */
    double ts, scale;
    double b[3], a[3], zi[2];/* the zero-phase filter's section and its sosfilt_zi */
    int64_t PQ;              /* RBFNN: padding of the robustness filter Q on the correction (0: none) */
    double qb[3], qa[3], qzi[2], zq[2];   /* Q's section, its sosfilt_zi and its running state */
    double Q, c_update;      /* RBFNN: Q and -alpha K Q */
    int64_t pos;             /* sample position in the cycle [0, N + gap) */
    int64_t rep;             /* repetitions finished */
    int learn_rep;           /* this repetition's record feeds an update */
    int need_fit;            /* input mode: features and initial fit after the first repetition */
    int check_xd;            /* input mode: x_d known, compare the input with it */
    double sum_e2;
    int64_t pushed;          /* forward filter pass: signal samples pushed */
    double zf[2], zb[2];     /* forward / backward filter state */
    int phase;               /* work between repetitions: PH_IDLE, PH_FIT1, PH_FIT2, PH_SWEEP, PH_QFWD, PH_QBWD */
    int update;              /* the work includes the learning update */
    int64_t cursor, chunk;   /* position in the phase, units per gap step */
    int64_t fit_E;           /* epochs of the initial fit (max over the points) */
    double fit_thr;
    int play, best, next;    /* command buffer indices (best -1: none yet) */
    double hold_x, hold_u;   /* first x_r (um) and u_ff (V) of the repetition just played: the gap moves to them */
    double ret_from;         /* the last x_r (um) played: where the gap's return move starts */
    double e_rms_last, best_e;
    int64_t best_rep;
    int stopped;
    double hist[MAX_PATIENCE + 1];
    int n_hist;
    double level_min;        /* guard: the lowest median of `patience` e_rms so far (0: none yet) */
    double xd_min, xd_max, vel_max, tgt_max;   /* input mode: statistics of the first repetition */
    uint64_t checksum;       /* of x_d (um), for the state file */
    int init_epochs;
} ModelState;

#endif
