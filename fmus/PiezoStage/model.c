/* PiezoStage: a piezo stage with its vendor servo controller, Eq. (2) of the paper:
 *   m x'' + b x' + k x + v_n + v_d = u
 * v_n: Bouc-Wen hysteresis h plus first-order creep; v_d: disturbance input d plus an
 * optional sinusoid. The controller (PID, the PD law of Eq. (4), LADRC or none) runs at
 * the sample time Ts with a computation delay; its output plus u_ff is saturated by the
 * amplifier and held for one sample.
 *
 * Integration: u is held constant over a sample and Bouc-Wen is rate independent, so h
 * only changes at the sample instants (an exact jump map below). What remains between
 * instants is linear and time invariant: it is stepped with its exact zero-order-hold
 * discretisation (matrix exponential), in n_sub sub-steps so that the periodic
 * disturbance is sampled finely. No stiffness or step-size error from the 2 kHz mode,
 * which RK4 at 10 kHz would resolve only with many sub-steps. */
#include <math.h>
#include <string.h>
#include "instance.h"

#define PI 3.14159265358979323846

enum { CTRL_PID = 0, CTRL_PD = 1, CTRL_LADRC = 2, CTRL_NONE = 3 };

#define S (inst->s.model)

double model_sample_time(const Instance *inst) { return inst->s.values[VR_Ts]; }

void model_start(Instance *inst) { memset(&S, 0, sizeof S); }

/* ---- exact discretisation: expm of the augmented 4x4 matrix [A B; 0 0] * h ---- */
static void mat4_mul(const double *a, const double *b, double *out) {
    double r[16];
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) {
            double s = 0;
            for (int k = 0; k < 4; k++) s += a[4 * i + k] * b[4 * k + j];
            r[4 * i + j] = s;
        }
    memcpy(out, r, sizeof r);
}

static void expm4(const double *m, double *out) {
    double norm = 0;
    for (int i = 0; i < 4; i++) {
        double row = 0;
        for (int j = 0; j < 4; j++) row += fabs(m[4 * i + j]);
        if (row > norm) norm = row;
    }
    int sq = norm > 0.5 ? (int)ceil(log2(norm / 0.5)) : 0;
    double a[16], term[16], sum[16];
    for (int i = 0; i < 16; i++) a[i] = m[i] / ldexp(1.0, sq);
    memset(sum, 0, sizeof sum);
    memset(term, 0, sizeof term);
    for (int i = 0; i < 4; i++) sum[5 * i] = term[5 * i] = 1.0;
    for (int k = 1; k <= 16; k++) {
        mat4_mul(term, a, term);
        for (int i = 0; i < 16; i++) { term[i] /= k; sum[i] += term[i]; }
    }
    for (int i = 0; i < sq; i++) mat4_mul(sum, sum, sum);
    memcpy(out, sum, sizeof sum);
}

const char *model_prepare(Instance *inst) {
    double m = V(inst, m), b = V(inst, b), k = V(inst, k);
    double a = V(inst, creep_ratio), tau = V(inst, creep_tau);
    double hs = V(inst, Ts) / V(inst, n_sub);
    if (V(inst, u_min) >= V(inst, u_max)) return "u_min must be below u_max";
    if ((int)V(inst, delay_samples) > MAX_DELAY) return "delay_samples is too large";
    /* state z = [x, v, c], input f = u - h - v_d */
    double M[16] = {
        0, 1, 0, 0,
        -k / m, -b / m, a / m, (1 - a) / m,
        0, 0, -1 / tau, 1 / tau,
        0, 0, 0, 0 };
    for (int i = 0; i < 16; i++) M[i] *= hs;
    double E[16];
    expm4(M, E);
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) S.Phi[3 * i + j] = E[4 * i + j];
        S.Gam[i] = E[4 * i + 3];
    }
    return NULL;
}

/* ---- Bouc-Wen (n = 1): dh = Ad du - beta |du| h - gamma du |h|, exact over a jump du ---- */
static double bouc_wen_jump(double h, double du, double Ad, double beta, double gamma) {
    if (du == 0) return h;
    double s = du > 0 ? 1.0 : -1.0;
    for (int pass = 0; pass < 2 && du != 0; pass++) {
        double sh = h > 0 ? 1.0 : (h < 0 ? -1.0 : s);
        double c = beta * s + gamma * sh;           /* dh/du = Ad - c h while sign(h) = sh */
        if (fabs(c) < 1e-12) return h + Ad * du;
        double hinf = Ad / c;
        double next = hinf + (h - hinf) * exp(-c * du);
        if (next * h >= 0 || h == 0) return next;   /* no zero crossing */
        double du0 = -log(hinf / (hinf - h)) / c;   /* where h reaches zero */
        h = 0;
        du -= du0;
    }
    return h;
}

/* ---- sensor noise: splitmix64 and Box-Muller, reproducible from noise_seed ---- */
static double uniform01(ModelState *st) {
    uint64_t z = (st->rng += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    z ^= z >> 31;
    return ((double)(z >> 11) + 0.5) / 9007199254740992.0;
}

static double gaussian(ModelState *st) {
    if (st->has_spare) { st->has_spare = 0; return st->spare; }
    double u1 = uniform01(st), u2 = uniform01(st);
    double r = sqrt(-2.0 * log(u1));
    st->spare = r * sin(2 * PI * u2);
    st->has_spare = 1;
    return r * cos(2 * PI * u2);
}

static double measure(Instance *inst) {
    double y = V(inst, sensor_gain) * S.x;
    if (V(inst, noise_rms) > 0) y += V(inst, noise_rms) * gaussian(&S);
    double q = V(inst, quant_step);
    if (q > 0) y = q * round(y / q);
    return y;
}

static void publish(Instance *inst) {
    V(inst, x) = S.y;
    V(inst, x_true) = S.x;
    V(inst, u) = S.u_applied;
}

const char *model_initialize(Instance *inst) {
    double seed = V(inst, noise_seed);
    memset(&S, 0, offsetof(ModelState, Phi));   /* keep the discretisation */
    S.rng = (uint64_t)(int64_t)seed * 0x2545F4914F6CDD1DULL + 1;
    S.y = measure(inst);
    S.y_prev = S.y;
    S.r_prev = V(inst, x_r);
    publish(inst);
    return NULL;
}

static double saturate(Instance *inst, double u) {
    return fmin(fmax(u, V(inst, u_min)), V(inst, u_max));
}

/* The controller's command for this sample, saturated, with anti-windup. */
static double controller(Instance *inst) {
    double r = V(inst, x_r), y = S.y, ts = V(inst, Ts), uff = V(inst, u_ff);
    double e = r - y, u;
    switch ((int)V(inst, controller)) {
    case CTRL_PID: {
        double d = V(inst, Kd) * (e - S.e_prev) / ts;
        double integ = S.integ + V(inst, Ki) * ts * e;
        u = V(inst, Kp) * e + integ + d + uff;
        /* clamping anti-windup: no integration further into saturation */
        if (!((u > V(inst, u_max) && e > 0) || (u < V(inst, u_min) && e < 0))) S.integ = integ;
        else u = V(inst, Kp) * e + S.integ + d + uff;
        break;
    }
    case CTRL_PD:
        u = V(inst, pd_K) * ((r - S.r_prev) / ts - (y - S.y_prev) / ts + V(inst, pd_alpha) * e) + uff;
        break;
    case CTRL_LADRC: {
        double b0 = V(inst, ladrc_b0), w0 = V(inst, ladrc_w0), wc = V(inst, ladrc_wc);
        double eo = y - S.z1;
        S.z1 += ts * (S.z2 + b0 * S.u_last + 2 * w0 * eo);
        S.z2 += ts * (w0 * w0 * eo);
        u = (wc * (r - S.z1) - S.z2) / b0 + uff;
        break;
    }
    default:
        u = uff;
    }
    S.e_prev = e;
    S.r_prev = r;
    S.y_prev = y;
    S.u_last = saturate(inst, u);
    return S.u_last;
}

const char *model_sample(Instance *inst) {
    double u_new = controller(inst);
    int delay = (int)V(inst, delay_samples);
    if (delay > 0) {   /* the command computed now is applied `delay` samples later */
        double out = S.queue[S.q_head];
        S.queue[S.q_head] = u_new;
        S.q_head = (S.q_head + 1) % delay;
        u_new = out;
    }
    S.h = bouc_wen_jump(S.h, u_new - S.u_applied, V(inst, bw_Ad), V(inst, bw_beta), V(inst, bw_gamma));
    S.u_applied = u_new;

    int n = (int)V(inst, n_sub);
    double hs = V(inst, Ts) / n, t = current_time(inst);
    double w = 2 * PI * V(inst, dist_freq), amp = V(inst, dist_amp);
    for (int i = 0; i < n; i++) {
        double vd = V(inst, d) + (amp != 0 ? amp * sin(w * (t + (i + 0.5) * hs) + V(inst, dist_phase)) : 0);
        double f = S.u_applied - S.h - vd;
        double z[3] = { S.x, S.v, S.c };
        S.x = S.Phi[0] * z[0] + S.Phi[1] * z[1] + S.Phi[2] * z[2] + S.Gam[0] * f;
        S.v = S.Phi[3] * z[0] + S.Phi[4] * z[1] + S.Phi[5] * z[2] + S.Gam[1] * f;
        S.c = S.Phi[6] * z[0] + S.Phi[7] * z[1] + S.Phi[8] * z[2] + S.Gam[2] * f;
    }
    if (!isfinite(S.x) || !isfinite(S.v)) return "the stage state is no longer finite (unstable controller settings?)";
    S.y = measure(inst);
    publish(inst);
    return NULL;
}
