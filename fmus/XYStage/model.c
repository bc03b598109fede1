/* XYStage: two axes of the PiezoStage physics and servo (fmus/common/piezo_axis.h), each with its own
 * parameters, coupled mechanically through a 2x2 stiffness and a 2x2 inertia matrix:
 *
 *   M [x''; y''] + B [x'; y'] + K [x; y] = [(1 - a_x) f_x + a_x c_x; (1 - a_y) f_y + a_y c_y]
 *   M = [m_x, -m_xy m_x; -m_yx m_y, m_y],  B = diag(b_x, b_y),  K = [k_x, -k_xy k_x; -k_yx k_y, k_y]
 *
 * (creep c and the drive f = u - h - v_d per axis, as in PiezoStage). With u_x = 0 and X at rest,
 * x = k_xy y; an acceleration y'' of Y adds m_xy y'' to X's. Each axis has its own servo, sampled at the
 * one Ts. With all four coupling parameters 0, each axis is stepped with exactly PiezoStage's code and
 * discretisation, so that each is bit-identical to a PiezoStage with the same parameters (and, for X,
 * the same noise_seed). Otherwise the coupled linear part (6 states, 2 inputs) is stepped with its exact
 * zero-order-hold discretisation, the matrix exponential of the augmented 8x8 [A B; 0 0] Ts / n_sub.
 * See fmus/XYStage/README.md. */
#include <math.h>
#include <string.h>
#include "instance.h"

#define S (inst->s.model)
#define PX(name) V(inst, name##_x)
#define PY(name) V(inst, name##_y)

static AxisParams params_x(const Instance *inst) {
    AxisParams p = AXIS_PARAMS(PX, V(inst, Ts), V(inst, n_sub));
    return p;
}

static AxisParams params_y(const Instance *inst) {
    AxisParams p = AXIS_PARAMS(PY, V(inst, Ts), V(inst, n_sub));
    return p;
}

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }

void model_start(Instance *inst) { memset(&S, 0, sizeof S); }

/* The augmented continuous matrix [A B; 0 0] (8x8) of the coupled axes, over z = [x, v_x, c_x, y, v_y, c_y]
 * and f = [f_x, f_y]: the rows of v_x' and v_y' solve M [x''; y''] = -B z' - K z + forcing. */
static void coupled_matrix(const Instance *inst, const AxisParams *px, const AxisParams *py, double *M8) {
    double Ax[9], Bx[3], Ay[9], By[3];
    axis_linear_part(px, Ax, Bx);
    axis_linear_part(py, Ay, By);
    double gx[8] = { Ax[3], Ax[4], Ax[5], px->k / px->m * V(inst, k_xy), 0, 0, Bx[1], 0 };   /* G_x / m_x */
    double gy[8] = { py->k / py->m * V(inst, k_yx), 0, 0, Ay[3], Ay[4], Ay[5], 0, By[1] };   /* G_y / m_y */
    double mxy = V(inst, m_xy), myx = V(inst, m_yx), D = 1 - mxy * myx;
    memset(M8, 0, sizeof(double) * 64);
    for (int j = 0; j < 3; j++) {
        M8[8 * 0 + j] = Ax[j];                   /* x' = v_x */
        M8[8 * 2 + j] = Ax[6 + j];               /* c_x' = (f_x - c_x) / tau_x */
        M8[8 * 3 + 3 + j] = Ay[j];               /* y' = v_y */
        M8[8 * 5 + 3 + j] = Ay[6 + j];
    }
    M8[8 * 2 + 6] = Bx[2];
    M8[8 * 5 + 7] = By[2];
    for (int j = 0; j < 8; j++) {
        M8[8 * 1 + j] = (gx[j] + mxy * gy[j]) / D;   /* x'' */
        M8[8 * 4 + j] = (gy[j] + myx * gx[j]) / D;   /* y'' */
    }
}

const char *model_prepare(Instance *inst) {
    AxisParams px = params_x(inst), py = params_y(inst);
    const char *err = axis_check(&px, "_x", inst->message, sizeof inst->message);
    if (!err) err = axis_check(&py, "_y", inst->message, sizeof inst->message);
    if (err) return err;
    axis_discretise(&px, S.ax.Phi, S.ax.Gam);
    axis_discretise(&py, S.ay.Phi, S.ay.Gam);
    S.coupled = V(inst, k_xy) != 0 || V(inst, k_yx) != 0 || V(inst, m_xy) != 0 || V(inst, m_yx) != 0;
    if (S.coupled) {
        double M8[64], E8[64], hs = px.Ts / px.n_sub;
        coupled_matrix(inst, &px, &py, M8);
        for (int i = 0; i < 64; i++) M8[i] *= hs;
        axis_expm(M8, E8, 8);
        for (int i = 0; i < 6; i++) {
            for (int j = 0; j < 6; j++) S.Phi6[6 * i + j] = E8[8 * i + j];
            S.Gam6[2 * i] = E8[8 * i + 6];
            S.Gam6[2 * i + 1] = E8[8 * i + 7];
        }
    }
    return NULL;
}

static void coupled_substep(Instance *inst, double fx, double fy) {
    double z[6] = { S.ax.x, S.ax.v, S.ax.c, S.ay.x, S.ay.v, S.ay.c }, n[6];
    for (int i = 0; i < 6; i++) {
        double s = S.Gam6[2 * i] * fx + S.Gam6[2 * i + 1] * fy;
        for (int j = 0; j < 6; j++) s += S.Phi6[6 * i + j] * z[j];
        n[i] = s;
    }
    S.ax.x = n[0]; S.ax.v = n[1]; S.ax.c = n[2];
    S.ay.x = n[3]; S.ay.v = n[4]; S.ay.c = n[5];
}

static void publish(Instance *inst) {
    V(inst, x) = S.ax.y;
    V(inst, x_true) = S.ax.x;
    V(inst, u_x) = S.ax.u_applied;
    V(inst, y) = S.ay.y;
    V(inst, y_true) = S.ay.x;
    V(inst, u_y) = S.ay.u_applied;
}

const char *model_initialize(Instance *inst) {
    AxisParams px = params_x(inst), py = params_y(inst);
    int64_t seed = (int64_t)V(inst, noise_seed);
    /* X: PiezoStage's noise for this seed; Y: the stream of seed + 2^32, which no 32-bit seed gives X */
    axis_initialize(&S.ax, &px, axis_rng_seed(seed), V(inst, x_r));
    axis_initialize(&S.ay, &py, axis_rng_seed(seed + 0x100000000LL), V(inst, y_r));
    publish(inst);
    return NULL;
}

const char *model_sample(Instance *inst) {
    AxisParams px = params_x(inst), py = params_y(inst);
    axis_command(&S.ax, &px, V(inst, x_r), V(inst, u_ff_x));
    axis_command(&S.ay, &py, V(inst, y_r), V(inst, u_ff_y));
    double t = current_time(inst);
    for (int i = 0; i < px.n_sub; i++) {
        double fx = axis_drive(&S.ax, &px, V(inst, d_x), t, i), fy = axis_drive(&S.ay, &py, V(inst, d_y), t, i);
        if (S.coupled) {
            coupled_substep(inst, fx, fy);
        } else {
            axis_substep(&S.ax, fx);
            axis_substep(&S.ay, fy);
        }
    }
    if (!axis_finite(&S.ax) || !axis_finite(&S.ay))
        return "the stage state is no longer finite (unstable controller settings?)";
    S.ax.y = axis_measure(&S.ax, &px);
    S.ay.y = axis_measure(&S.ay, &py);
    publish(inst);
    return NULL;
}
