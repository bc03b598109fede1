/* PiezoStage: a piezo stage with its vendor servo controller, Eq. (2) of the paper:
 *   m x'' + b x' + k x + v_n + v_d = u
 * v_n: Bouc-Wen hysteresis h plus first-order creep; v_d: disturbance input d plus an
 * optional sinusoid. The controller (PID, the PD law of Eq. (4), LADRC or none) runs at
 * the sample time Ts with a computation delay; its output plus u_ff is saturated by the
 * amplifier and held for one sample.
 *
 * Integration: u is held constant over a sample and Bouc-Wen is rate independent, so h
 * only changes at the sample instants (an exact jump map). What remains between
 * instants is linear and time invariant: it is stepped with its exact zero-order-hold
 * discretisation (matrix exponential), in n_sub sub-steps so that the periodic
 * disturbance is sampled finely. No stiffness or step-size error from the 2 kHz mode,
 * which RK4 at 10 kHz would resolve only with many sub-steps.
 *
 * The axis itself (physics, sensor, servo) is fmus/common/piezo_axis.h, which fmus/XYStage
 * uses for each of its two axes; this file maps the FMU's variables onto it. */
#include <math.h>
#include <string.h>
#include "instance.h"

#define S (inst->s.model)
#define P(name) V(inst, name)

static AxisParams params(const Instance *inst) {
    AxisParams p = AXIS_PARAMS(P, V(inst, Ts), V(inst, n_sub));
    return p;
}

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }

void model_start(Instance *inst) { memset(&S, 0, sizeof S); }

const char *model_prepare(Instance *inst) {
    AxisParams p = params(inst);
    const char *err = axis_check(&p, "", inst->message, sizeof inst->message);
    if (err) return err;
    axis_discretise(&p, S.Phi, S.Gam);
    return NULL;
}

static void publish(Instance *inst) {
    V(inst, x) = S.y;
    V(inst, x_true) = S.x;
    V(inst, u) = S.u_applied;
}

const char *model_initialize(Instance *inst) {
    AxisParams p = params(inst);
    axis_initialize(&S, &p, axis_rng_seed((int64_t)V(inst, noise_seed)), V(inst, x_r));
    publish(inst);
    return NULL;
}

const char *model_sample(Instance *inst) {
    AxisParams p = params(inst);
    axis_command(&S, &p, V(inst, x_r), V(inst, u_ff));
    double t = current_time(inst);
    for (int i = 0; i < p.n_sub; i++) axis_substep(&S, axis_drive(&S, &p, V(inst, d), t, i));
    if (!axis_finite(&S)) return "the stage state is no longer finite (unstable controller settings?)";
    S.y = axis_measure(&S, &p);
    publish(inst);
    return NULL;
}
