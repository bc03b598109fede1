/* One axis of the closed-loop piezo stage: its physics and its servo, written once for the models that
 * have such axes (fmus/PiezoStage: one, fmus/XYStage: two). Header-only (static inline: nothing is
 * exported, however the FMU is compiled) and free of the FMI plumbing: a model fills an AxisParams from
 * its own variables and calls these functions. See fmus/PiezoStage/README.md for the equations:
 *   m x'' + b x' + k x = (1 - a_c) f + a_c c,   c' = (f - c) / tau_c,   f = u - h - v_d
 * h: Bouc-Wen hysteresis, advanced exactly at the sample instants (u is held between them); the linear
 * part is stepped with its exact zero-order-hold discretisation in n_sub sub-steps per sample. */
#ifndef REFLEARN_PIEZO_AXIS_H
#define REFLEARN_PIEZO_AXIS_H

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#define MAX_DELAY 16
#define AXIS_PI 3.14159265358979323846

enum { CTRL_PID = 0, CTRL_PD = 1, CTRL_LADRC = 2, CTRL_NONE = 3 };

/* The state of one axis, captured whole by get/set FMU state (it is part of the model's ModelState). */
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
    double Phi[9], Gam[3];    /* exact ZOH discretisation of the linear part over Ts / n_sub (kept by axis_initialize) */
} PiezoAxis;

/* One axis's parameters (PiezoStage's names), copied from the model's variables. */
typedef struct {
    double Ts, m, b, k, bw_Ad, bw_beta, bw_gamma, creep_ratio, creep_tau, dist_amp, dist_freq, dist_phase;
    double u_min, u_max, sensor_gain, noise_rms, quant_step, Kp, Ki, Kd, pd_K, pd_alpha;
    double ladrc_b0, ladrc_w0, ladrc_wc;
    int controller, delay_samples, n_sub;
} AxisParams;

/* An AxisParams from a model's variables: P(name) gives the value of the axis's parameter `name`
 * (e.g. V(inst, name) for PiezoStage, V(inst, name##_x) for XYStage's X axis); Ts and n_sub are given. */
#define AXIS_PARAMS(P, TS, NSUB) { \
    .Ts = (TS), .m = P(m), .b = P(b), .k = P(k), .bw_Ad = P(bw_Ad), .bw_beta = P(bw_beta), \
    .bw_gamma = P(bw_gamma), .creep_ratio = P(creep_ratio), .creep_tau = P(creep_tau), \
    .dist_amp = P(dist_amp), .dist_freq = P(dist_freq), .dist_phase = P(dist_phase), \
    .u_min = P(u_min), .u_max = P(u_max), .sensor_gain = P(sensor_gain), .noise_rms = P(noise_rms), \
    .quant_step = P(quant_step), .Kp = P(Kp), .Ki = P(Ki), .Kd = P(Kd), .pd_K = P(pd_K), \
    .pd_alpha = P(pd_alpha), .ladrc_b0 = P(ladrc_b0), .ladrc_w0 = P(ladrc_w0), .ladrc_wc = P(ladrc_wc), \
    .controller = (int)P(controller), .delay_samples = (int)P(delay_samples), .n_sub = (int)(NSUB) }

/* ---- matrix exponential (scaling and squaring, 16 Taylor terms) of an n x n matrix, n <= 8 ---- */
static inline void axis_mat_mul(const double *a, const double *b, double *out, int n) {
    double r[64];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double s = 0;
            for (int k = 0; k < n; k++) s += a[n * i + k] * b[n * k + j];
            r[n * i + j] = s;
        }
    memcpy(out, r, sizeof(double) * n * n);
}

static inline void axis_expm(const double *m, double *out, int n) {
    double norm = 0;
    for (int i = 0; i < n; i++) {
        double row = 0;
        for (int j = 0; j < n; j++) row += fabs(m[n * i + j]);
        if (row > norm) norm = row;
    }
    int sq = norm > 0.5 ? (int)ceil(log2(norm / 0.5)) : 0;
    double a[64], term[64], sum[64];
    int nn = n * n;
    for (int i = 0; i < nn; i++) a[i] = m[i] / ldexp(1.0, sq);
    memset(sum, 0, sizeof sum);
    memset(term, 0, sizeof term);
    for (int i = 0; i < n; i++) sum[(n + 1) * i] = term[(n + 1) * i] = 1.0;
    for (int k = 1; k <= 16; k++) {
        axis_mat_mul(term, a, term, n);
        for (int i = 0; i < nn; i++) { term[i] /= k; sum[i] += term[i]; }
    }
    for (int i = 0; i < sq; i++) axis_mat_mul(sum, sum, sum, n);
    memcpy(out, sum, sizeof(double) * nn);
}

/* The parameters an axis cannot run with: a message in buf naming them with suffix sfx ("", "_x"), or NULL. */
static inline const char *axis_check(const AxisParams *p, const char *sfx, char *buf, size_t size) {
    if (p->u_min >= p->u_max) snprintf(buf, size, "u_min%s must be below u_max%s", sfx, sfx);
    else if (p->delay_samples > MAX_DELAY) snprintf(buf, size, "delay_samples%s is too large", sfx);
    else return NULL;
    return buf;
}

/* Row i of the continuous linear part z' = A z + B f, z = [x, v, c]: A[3x3] and B[3]. */
static inline void axis_linear_part(const AxisParams *p, double *A, double *B) {
    double m = p->m, b = p->b, k = p->k, a = p->creep_ratio, tau = p->creep_tau;
    double M[12] = {
        0, 1, 0, 0,
        -k / m, -b / m, a / m, (1 - a) / m,
        0, 0, -1 / tau, 1 / tau };
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) A[3 * i + j] = M[4 * i + j];
        B[i] = M[4 * i + 3];
    }
}

/* Phi, Gam of one uncoupled axis over a sub-step Ts / n_sub: expm of the augmented 4x4 [A B; 0 0] h. */
static inline void axis_discretise(const AxisParams *p, double *Phi, double *Gam) {
    double A[9], B[3], M[16], E[16];
    double hs = p->Ts / p->n_sub;
    axis_linear_part(p, A, B);
    memset(M, 0, sizeof M);
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) M[4 * i + j] = A[3 * i + j];
        M[4 * i + 3] = B[i];
    }
    for (int i = 0; i < 16; i++) M[i] *= hs;
    axis_expm(M, E, 4);
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) Phi[3 * i + j] = E[4 * i + j];
        Gam[i] = E[4 * i + 3];
    }
}

/* ---- Bouc-Wen (n = 1): dh = Ad du - beta |du| h - gamma du |h|, exact over a jump du ---- */
static inline double axis_bouc_wen_jump(double h, double du, double Ad, double beta, double gamma) {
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

/* ---- sensor noise: splitmix64 and Box-Muller, reproducible from the seed ---- */
static inline uint64_t axis_rng_seed(int64_t seed) { return (uint64_t)seed * 0x2545F4914F6CDD1DULL + 1; }

static inline double axis_uniform01(PiezoAxis *st) {
    uint64_t z = (st->rng += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    z ^= z >> 31;
    return ((double)(z >> 11) + 0.5) / 9007199254740992.0;
}

static inline double axis_gaussian(PiezoAxis *st) {
    if (st->has_spare) { st->has_spare = 0; return st->spare; }
    double u1 = axis_uniform01(st), u2 = axis_uniform01(st);
    double r = sqrt(-2.0 * log(u1));
    st->spare = r * sin(2 * AXIS_PI * u2);
    st->has_spare = 1;
    return r * cos(2 * AXIS_PI * u2);
}

/* The sensor: gain, noise, quantisation of the true position. */
static inline double axis_measure(PiezoAxis *st, const AxisParams *p) {
    double y = p->sensor_gain * st->x;
    if (p->noise_rms > 0) y += p->noise_rms * axis_gaussian(st);
    double q = p->quant_step;
    if (q > 0) y = q * round(y / q);
    return y;
}

/* At the end of initialisation: everything at rest (the discretisation kept), noise seeded, first measurement. */
static inline void axis_initialize(PiezoAxis *st, const AxisParams *p, uint64_t rng, double x_r) {
    memset(st, 0, offsetof(PiezoAxis, Phi));
    st->rng = rng;
    st->y = axis_measure(st, p);
    st->y_prev = st->y;
    st->r_prev = x_r;
}

static inline double axis_saturate(const AxisParams *p, double u) { return fmin(fmax(u, p->u_min), p->u_max); }

/* The controller's command for this sample, saturated, with anti-windup. */
static inline double axis_controller(PiezoAxis *st, const AxisParams *p, double r, double uff) {
    double y = st->y, ts = p->Ts;
    double e = r - y, u;
    switch (p->controller) {
    case CTRL_PID: {
        double d = p->Kd * (e - st->e_prev) / ts;
        double integ = st->integ + p->Ki * ts * e;
        u = p->Kp * e + integ + d + uff;
        /* clamping anti-windup: no integration further into saturation */
        if (!((u > p->u_max && e > 0) || (u < p->u_min && e < 0))) st->integ = integ;
        else u = p->Kp * e + st->integ + d + uff;
        break;
    }
    case CTRL_PD:
        u = p->pd_K * ((r - st->r_prev) / ts - (y - st->y_prev) / ts + p->pd_alpha * e) + uff;
        break;
    case CTRL_LADRC: {
        double b0 = p->ladrc_b0, w0 = p->ladrc_w0, wc = p->ladrc_wc;
        double eo = y - st->z1;
        st->z1 += ts * (st->z2 + b0 * st->u_last + 2 * w0 * eo);
        st->z2 += ts * (w0 * w0 * eo);
        u = (wc * (r - st->z1) - st->z2) / b0 + uff;
        break;
    }
    default:
        u = uff;
    }
    st->e_prev = e;
    st->r_prev = r;
    st->y_prev = y;
    st->u_last = axis_saturate(p, u);
    return st->u_last;
}

/* At a sample instant: the controller runs on the last measurement, its command goes through the
 * computation delay, and the amplifier voltage and the hysteresis jump to their new values. */
static inline void axis_command(PiezoAxis *st, const AxisParams *p, double x_r, double u_ff) {
    double u_new = axis_controller(st, p, x_r, u_ff);
    int delay = p->delay_samples;
    if (delay > 0) {   /* the command computed now is applied `delay` samples later */
        double out = st->queue[st->q_head];
        st->queue[st->q_head] = u_new;
        st->q_head = (st->q_head + 1) % delay;
        u_new = out;
    }
    st->h = axis_bouc_wen_jump(st->h, u_new - st->u_applied, p->bw_Ad, p->bw_beta, p->bw_gamma);
    st->u_applied = u_new;
}

/* f = u - h - v_d driving the linear part during sub-step i of the sample that starts at t. */
static inline double axis_drive(const PiezoAxis *st, const AxisParams *p, double d, double t, int i) {
    double hs = p->Ts / p->n_sub;
    double w = 2 * AXIS_PI * p->dist_freq, amp = p->dist_amp;
    double vd = d + (amp != 0 ? amp * sin(w * (t + (i + 0.5) * hs) + p->dist_phase) : 0);
    return st->u_applied - st->h - vd;
}

/* One sub-step of an uncoupled axis with its own Phi, Gam. */
static inline void axis_substep(PiezoAxis *st, double f) {
    double z[3] = { st->x, st->v, st->c };
    st->x = st->Phi[0] * z[0] + st->Phi[1] * z[1] + st->Phi[2] * z[2] + st->Gam[0] * f;
    st->v = st->Phi[3] * z[0] + st->Phi[4] * z[1] + st->Phi[5] * z[2] + st->Gam[1] * f;
    st->c = st->Phi[6] * z[0] + st->Phi[7] * z[1] + st->Phi[8] * z[2] + st->Gam[2] * f;
}

static inline int axis_finite(const PiezoAxis *st) { return isfinite(st->x) && isfinite(st->v); }

#endif
