/* ReferenceLearner: learns the reference x_r of a closed-loop stage over repetitions of one
 * task, in C, as python/reflearn/learn/rbfnn.py (method 0), python/reflearn/learn/ilc.py
 * (method 1: target x_r, method 2: target u_ff) and python/reflearn/learn/guard.py do
 * between the iterations of our master. Internally everything is in um (the host unit times `scale`).
 * The RBFNN's robustness filter Q (q_cutoff) is a second zero-phase pass, over the correction
 * x_r - x_init after Eq. 22, run in the gap after the update's sweep (two more passes over N + 18).
 *
 * Timing (the master's convention: inputs held over [t_k, t_k+1), outputs read at t_k):
 * repetition j covers cycle samples [0, N), then `gap` samples. After initialisation and
 * after the step ending at t_k the output is x_r[k]; the step from t_k records the input
 * x as sample k (x[k], paired with x_r[k] and x_d[k] as in the master's record). After the
 * step that records sample N-1: e_rms, best, guard; the update (zero-phase filter, Eq. 22
 * or the ILC step) is then spread in equal chunks over the gap steps (all of it in that
 * step when gap = 0). The forward filter pass runs sample by sample during the repetition.
 *
 * The zero-phase filter is scipy.signal.sosfiltfilt(butter(2, fc, fs=1/Ts, output='sos'))
 * with its defaults: odd extension of padlen = 3 * ntaps samples at both ends, initial
 * conditions sosfilt_zi scaled by the first sample of each pass, forward then backward.
 * The derivative is np.gradient: central differences inside, one-sided at the ends.
 *
 * Real time: no allocation and no file I/O after initialisation (buffers in exitInit from
 * `period`, the state file read there and written in fmiTerminate); every doStep does
 * O(1) work per sample except the last sample of a repetition with gap = 0 (O(N)) and
 * the gap steps (O(N / gap) each). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "instance.h"

#define S (inst->s.model)
#define XD_FILE "x_d.csv"
#define XINIT_FILE "x_init.csv"
#define STATE_MAGIC "RLLEARN1"
#define STATE_VERSION 2u      /* 2: the guard's lowest level (the drift rule) */

enum { PH_IDLE = 0, PH_FIT1, PH_FIT2, PH_SWEEP, PH_QFWD, PH_QBWD };
enum { M_RBFNN = 0, M_ILC_XR = 1, M_ILC_UFF = 2 };

typedef struct {
    int64_t N, P, PQ;      /* the layout this block was allocated for */
    int nodes;
    size_t count;          /* doubles in mem */
    double *mem;
    double *xd, *xinit, *cmd[2], *e, *y, *q, *W, *Sa;
} Buffers;

#define B ((Buffers *)inst->data)

static void buffers_free(void *p) {
    Buffers *b = (Buffers *)p;
    if (!b) return;
    free(b->mem);
    free(b);
}

static size_t layout_count(int64_t N, int64_t P, int64_t PQ, int nodes) {
    return (size_t)(5 * N + (N + 2 * P) + (PQ > 0 ? N + 2 * PQ : 0) + 2 * N * (int64_t)nodes);
}

static void layout(Buffers *b) {
    double *p = b->mem;
    int64_t N = b->N;
    b->xd = p; p += N;
    b->xinit = p; p += N;
    b->cmd[0] = p; p += N;
    b->cmd[1] = p; p += N;
    b->e = p; p += N;
    b->y = p; p += N + 2 * b->P;
    b->q = p; p += b->PQ > 0 ? N + 2 * b->PQ : 0;
    b->W = p; p += N * b->nodes;
    b->Sa = p;
}

/* (Re)allocate the buffers for N samples; at initialisation only. */
static const char *buffers_alloc(Instance *inst, int64_t N, int64_t P, int64_t PQ, int nodes) {
    if (!inst->data) {
        inst->data = calloc(1, sizeof(Buffers));
        if (!inst->data) return "out of memory";
        inst->data_free = buffers_free;
    }
    Buffers *b = B;
    size_t count = layout_count(N, P, PQ, nodes);
    if (b->mem && b->count == count && b->N == N && b->P == P && b->PQ == PQ && b->nodes == nodes) {
        memset(b->mem, 0, count * sizeof(double));
        return NULL;
    }
    free(b->mem);
    b->mem = (double *)calloc(count ? count : 1, sizeof(double));
    if (!b->mem) {
        b->count = 0;
        snprintf(inst->message, sizeof inst->message, "out of memory for period %lld (%zu doubles)", (long long)N, count);
        return inst->message;
    }
    b->count = count;
    b->N = N; b->P = P; b->PQ = PQ; b->nodes = nodes;
    layout(b);
    return NULL;
}

/* ---------------------------------------------------------------- tables */

typedef struct { size_t n; double *t, *v; } Column;

/* Read resources/NAME: header line, '#' comments, rows "time,value". Returns 0 when the file
 * does not exist (col->n = 0), 1 when read, -1 with inst->message on an error. */
static int table_read(Instance *inst, const char *name, Column *col) {
    char path[sizeof inst->resources + 64];
    col->n = 0; col->t = col->v = NULL;
    if (!inst->resources[0]) return 0;
    snprintf(path, sizeof path, "%s%s", inst->resources, name);
    FILE *f = fopen(path, "r");
    if (!f) return 0;
    size_t cap = 0, line_no = 0;
    int header = 1;
    char line[512];
    while (fgets(line, sizeof line, f)) {
        line_no++;
        char *p = line;
        while (*p == ' ' || *p == '\t') p++;
        if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0') continue;
        if (header) { header = 0; continue; }
        char *end;
        double t = strtod(p, &end);
        int bad = end == p || !isfinite(t);
        p = end;
        while (*p == ' ' || *p == '\t') p++;
        if (!bad && *p == ',') p++; else bad = 1;
        double v = bad ? 0 : strtod(p, &end);
        if (!bad && (end == p || !isfinite(v))) bad = 1;
        if (bad) {
            snprintf(inst->message, sizeof inst->message, "%s, line %zu: expected two finite numbers time,value", path, line_no);
            goto fail;
        }
        if (col->n == cap) {
            size_t c = cap ? 2 * cap : 4096;
            double *a = (double *)realloc(col->t, c * sizeof *a);
            if (!a) goto oom;
            col->t = a;
            a = (double *)realloc(col->v, c * sizeof *a);
            if (!a) goto oom;
            col->v = a;
            cap = c;
        }
        col->t[col->n] = t;
        col->v[col->n] = v;
        col->n++;
    }
    fclose(f);
    if (col->n < 2) {
        snprintf(inst->message, sizeof inst->message, "%s: needs at least two rows, has %zu", path, col->n);
        goto fail_closed;
    }
    for (size_t i = 1; i < col->n; i++) {
        double expect = col->t[0] + (double)i * S.ts;
        if (fabs(col->t[i] - expect) > 1e-6 * S.ts + 1e-12 * fabs(expect)) {
            snprintf(inst->message, sizeof inst->message, "%s: row %zu is at t = %.12g s, expected %.12g s "
                     "(the time column must advance by Ts = %.12g s)", path, i + 1, col->t[i], expect, S.ts);
            goto fail_closed;
        }
    }
    return 1;
oom:
    snprintf(inst->message, sizeof inst->message, "out of memory reading %s", path);
fail:
    fclose(f);
fail_closed:
    free(col->t); free(col->v);
    col->t = col->v = NULL;
    col->n = 0;
    return -1;
}

/* ---------------------------------------------------------------- filter */

typedef struct { double re, im; } Cx;
static Cx cx(double re, double im) { Cx z = { re, im }; return z; }
static Cx cmul(Cx a, Cx b) { return cx(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re); }
/* numpy's complex division (Smith's method) */
static Cx cdiv(Cx a, Cx b) {
    double ar = fabs(b.re), ai = fabs(b.im);
    if (ar >= ai) {
        double rat = b.im / b.re, scl = 1.0 / (b.re + b.im * rat);
        return cx((a.re + a.im * rat) * scl, (a.im - a.re * rat) * scl);
    }
    double rat = b.re / b.im, scl = 1.0 / (b.im + b.re * rat);
    return cx((a.re * rat + a.im) * scl, (a.im * rat - a.re) * scl);
}

/* butter(2, fc, fs, output='sos') and sosfilt_zi into b, a, zi, following scipy's steps
 * (buttap, lp2lp_zpk, bilinear_zpk with fs = 2, zpk2sos, lfilter_zi). */
static void butter2(Instance *inst, double fc, double *b, double *a, double *zi) {
    const double pi = 3.141592653589793;
    double Wn = 2 * fc / (1.0 / S.ts);
    double warped = 2 * 2.0 * tan(pi * Wn / 2.0);
    Cx p[2];
    for (int i = 0; i < 2; i++) {            /* buttap: p = -exp(1j pi m / (2N)), m = -1, 1 */
        double m = (double)(2 * i - 1), ang = pi * m / 4.0;
        p[i] = cx(-cos(ang), -sin(ang));
        p[i] = cx(warped * p[i].re, warped * p[i].im);   /* lp2lp */
    }
    double k = warped * warped;
    Cx fs2 = cx(4.0, 0.0);
    Cx pz[2], den = cx(1.0, 0.0);
    for (int i = 0; i < 2; i++) {
        pz[i] = cdiv(cx(fs2.re + p[i].re, p[i].im), cx(fs2.re - p[i].re, -p[i].im));
        den = i == 0 ? cx(fs2.re - p[i].re, -p[i].im) : cmul(den, cx(fs2.re - p[i].re, -p[i].im));
    }
    k = k * cdiv(cx(1.0, 0.0), den).re;
    Cx p1 = pz[0].im > 0 ? pz[0] : pz[1];   /* zpk2sos keeps the pole with positive imaginary part */
    Cx p2 = cx(p1.re, -p1.im);
    Cx m1 = cx(-p1.re, -p1.im), m2 = cx(-p2.re, -p2.im);
    b[0] = k * 1.0; b[1] = k * 2.0; b[2] = k * 1.0;
    a[0] = 1.0;
    a[1] = m2.re + m1.re;
    a[2] = cmul(m1, m2).re;
    /* lfilter_zi: solve [[1 + a1, -1], [a2, 1]] zi = [b1 - a1 b0, b2 - a2 b0] (LU, partial pivoting) */
    double A00 = 1.0 + a[1], A01 = -1.0, A10 = a[2], A11 = 1.0;
    double B0 = b[1] - a[1] * b[0], B1 = b[2] - a[2] * b[0];
    if (fabs(A00) < fabs(A10)) {
        double t;
        t = A00; A00 = A10; A10 = t;
        t = A01; A01 = A11; A11 = t;
        t = B0; B0 = B1; B1 = t;
    }
    double l = A10 * (1.0 / A00);
    double u11 = A11 - l * A01;
    double y1 = B1 - l * B0;
    zi[1] = y1 / u11;
    zi[0] = (B0 - zi[1] * A01) / A00;
}

static double section_of(const double *b, const double *a, double x, double *z) {
    double y = b[0] * x + z[0];
    z[0] = b[1] * x - a[1] * y + z[1];
    z[1] = b[2] * x - a[2] * y;
    return y;
}

/* the filter of e (RBFNN) or of the ILC's update */
static double section(const Instance *inst, double x, double *z) { return section_of(S.b, S.a, x, z); }

/* the RBFNN's robustness filter Q on the correction */
static double qsection(const Instance *inst, double x, double *z) { return section_of(S.qb, S.qa, x, z); }

/* The signal the filter sees: RBFNN e(k), ILC gain * e(min(k + lead, N - 1)). */
static double signal_at(const Instance *inst, int64_t k) {
    if (S.method == M_RBFNN) return B->e[k];
    int64_t j = k + S.lead < S.N ? k + S.lead : S.N - 1;
    return V(inst, ilc_gain) * B->e[j];
}

static int64_t signal_ready(const Instance *inst, int64_t recorded) {   /* signal samples known */
    if (S.method == M_RBFNN || recorded >= S.N) return recorded;
    int64_t r = recorded - S.lead;
    return r > 0 ? r : 0;
}

/* Forward pass: filter the newly known signal samples, up to `known` of them; with
 * known == N also the right padding. Writes y[0 .. N + 2P) (ext indices). */
static void forward_push(Instance *inst, int64_t known) {
    int64_t P = S.P, N = S.N;
    double *y = B->y;
    if (P == 0) return;                         /* no filter: the sweep reads the signal */
    if (S.pushed == 0) {
        if (known < P + 1) return;              /* the left padding needs signal[1 .. P] */
        double s0 = signal_at(inst, 0);
        double x0 = 2 * s0 - signal_at(inst, P);
        S.zf[0] = S.zi[0] * x0;
        S.zf[1] = S.zi[1] * x0;
        for (int64_t m = 0; m < P; m++) y[m] = section(inst, 2 * s0 - signal_at(inst, P - m), S.zf);
    }
    for (; S.pushed < known; S.pushed++) y[P + S.pushed] = section(inst, signal_at(inst, S.pushed), S.zf);
    if (known == N) {
        double sl = signal_at(inst, N - 1);
        for (int64_t m = 0; m < P; m++) y[P + N + m] = section(inst, 2 * sl - signal_at(inst, N - 2 - m), S.zf);
    }
}

/* ---------------------------------------------------------------- RBFNN */

static double offset_of(const Instance *inst, int j) {
    return ((double)j - (double)(S.nodes - 1) / 2) * V(inst, spacing);
}

/* Activations S(Z_k) of point k (rbfnn.RbfnnLearner.features / activations). */
static void activations(Instance *inst, int64_t k) {
    const double *xd = B->xd;
    int64_t N = S.N;
    double span = S.xd_max - S.xd_min;
    if (!(span > 1e-12)) span = 1e-12;
    double pos = 2 * (xd[k] - S.xd_min) / span - 1;
    double vel = k == 0 ? (xd[1] - xd[0]) / S.ts
               : k == N - 1 ? (xd[N - 1] - xd[N - 2]) / S.ts
               : (xd[k + 1] - xd[k - 1]) / (2. * S.ts);
    double vmax = S.vel_max > 1e-12 ? S.vel_max : 1e-12;
    vel = vel / vmax;
    double w = V(inst, width);
    for (int j = 0; j < S.nodes; j++) {
        double c0 = pos + offset_of(inst, j), c1 = vel + 0.0;
        double d0 = pos - c0, d1 = vel - c1;
        double d2 = d0 * d0 + d1 * d1;
        B->Sa[k * S.nodes + j] = exp(-d2 / (2 * (w * w)));
    }
}

static double point_reference(const Instance *inst, int64_t k) {
    const double *W = B->W + k * S.nodes, *Sa = B->Sa + k * S.nodes;
    double r = 0.0;
    for (int j = 0; j < S.nodes; j++) r += W[j] * Sa[j];
    return r;
}

/* Fit point k from W = 0: `epochs` updates (epochs < 0: until the residual passes the
 * threshold, at most init_max_epochs - 1 updates). Returns the updates done, or -1. */
static int64_t fit_point(Instance *inst, int64_t k, int64_t epochs) {
    double *W = B->W + k * S.nodes;
    const double *Sa = B->Sa + k * S.nodes;
    double target = B->xinit[k], s2 = 0.0;
    for (int j = 0; j < S.nodes; j++) { W[j] = 0.0; s2 += Sa[j] * Sa[j]; }
    double g = V(inst, init_rate) / s2;
    int64_t limit = epochs >= 0 ? epochs : (int64_t)V(inst, init_max_epochs) - 1;
    for (int64_t e = 0;; e++) {
        double r = target - point_reference(inst, k);
        if (epochs < 0 && fabs(r) <= S.fit_thr) return e;
        if (e == limit) return epochs >= 0 ? e : -1;
        double gr = g * r;
        for (int j = 0; j < S.nodes; j++) W[j] += gr * Sa[j];
    }
}

/* Eq. (22) at point k with the low-passed error f = y[P ..]: W_k -= alpha K Q eps(k) S_k. */
static void rbfnn_update(Instance *inst, int64_t k) {
    const double *f = B->y + S.P;
    int64_t N = S.N;
    double de = k == 0 ? (f[1] - f[0]) / S.ts
              : k == N - 1 ? (f[N - 1] - f[N - 2]) / S.ts
              : (f[k + 1] - f[k - 1]) / (2. * S.ts);
    double eps = de + V(inst, alpha) * f[k];
    double c = S.c_update * eps;
    double *W = B->W + k * S.nodes;
    const double *Sa = B->Sa + k * S.nodes;
    for (int j = 0; j < S.nodes; j++) W[j] += c * Sa[j];
    B->cmd[S.next][k] = point_reference(inst, k);
}

static void ilc_update(Instance *inst, int64_t k) {
    double step = B->y[S.P + k];
    double *src = B->cmd[S.play], *dst = B->cmd[S.next];
    dst[k] = S.method == M_ILC_UFF ? src[k] - V(inst, error_to_volts) * step : src[k] - step;
}

/* ---------------------------------------------------------------- work between repetitions */

static int64_t units_total(const Instance *inst) {
    int64_t u = 0;
    if (S.phase == PH_FIT1) u += 2 * S.N;
    if (S.update) u += S.N + S.P;
    if (S.update && S.PQ > 0) u += 2 * (S.N + S.PQ) + S.PQ;
    return u;
}

/* The correction c(k) = x_r(k) - x_init(k) after Eq. (22), on sosfiltfilt's odd extension (ext index m). */
static double correction_ext(const Instance *inst, int64_t m) {
    int64_t N = S.N, PQ = S.PQ;
    const double *r = B->cmd[S.next], *xi = B->xinit;
    if (m < PQ) return 2 * (r[0] - xi[0]) - (r[PQ - m] - xi[PQ - m]);
    if (m < PQ + N) return r[m - PQ] - xi[m - PQ];
    int64_t j = N - 2 - (m - PQ - N);
    return 2 * (r[N - 1] - xi[N - 1]) - (r[j] - xi[j]);
}

/* W_k = (x_init(k) + c(k)) S_k / |S_k|^2 and the reference it gives: the filtered correction, in weights */
static void set_point(Instance *inst, int64_t k, double c) {
    double *W = B->W + k * S.nodes;
    const double *Sa = B->Sa + k * S.nodes;
    double s2 = 0.0;
    for (int j = 0; j < S.nodes; j++) s2 += Sa[j] * Sa[j];
    double a = (B->xinit[k] + c) / s2;
    for (int j = 0; j < S.nodes; j++) W[j] = a * Sa[j];
    B->cmd[S.next][k] = point_reference(inst, k);
}

static void finish_work(Instance *inst) {
    S.play = S.next;
    S.phase = PH_IDLE;
}

/* Do up to `budget` units (budget < 0: all). NULL, or an error message. */
static const char *work(Instance *inst, int64_t budget) {
    int64_t N = S.N, P = S.P;
    while (S.phase != PH_IDLE && budget != 0) {
        if (S.phase == PH_FIT1) {
            int64_t k = S.cursor;
            activations(inst, k);
            int64_t e = fit_point(inst, k, -1);
            if (e < 0) {
                snprintf(inst->message, sizeof inst->message, "RBFNN initialisation did not converge in %d epochs "
                         "(point %lld; init_tol %g, init_rate %g)", (int)V(inst, init_max_epochs), (long long)k,
                         V(inst, init_tol), V(inst, init_rate));
                return inst->message;
            }
            if (e > S.fit_E) S.fit_E = e;
            if (++S.cursor == N) { S.phase = PH_FIT2; S.cursor = 0; }
        } else if (S.phase == PH_FIT2) {
            int64_t k = S.cursor;
            fit_point(inst, k, S.fit_E);
            double r = B->xinit[k] - point_reference(inst, k);
            if (!(fabs(r) <= S.fit_thr)) {
                snprintf(inst->message, sizeof inst->message, "RBFNN initialisation: the residual of point %lld "
                         "grew back above the tolerance after %lld epochs", (long long)k, (long long)S.fit_E);
                return inst->message;
            }
            B->cmd[S.next][k] = point_reference(inst, k);
            if (++S.cursor == N) {
                S.init_epochs = (int)S.fit_E;
                S.need_fit = 0;
                if (S.update) { S.phase = PH_SWEEP; S.cursor = N + 2 * P - 1; S.zb[0] = S.zb[1] = 0; }
                else finish_work(inst);
            }
        } else if (S.phase == PH_SWEEP) {   /* the backward pass from ext index N + 2P - 1 down to P, with the update */
            int64_t i = S.cursor;
            double *y = B->y;
            if (P > 0) {
                if (i == N + 2 * P - 1) { S.zb[0] = S.zi[0] * y[i]; S.zb[1] = S.zi[1] * y[i]; }
                y[i] = section(inst, y[i], S.zb);
            } else {
                y[i] = signal_at(inst, i);
            }
            int64_t k = i - P;
            if (k >= 0 && k < N) {
                if (S.method == M_RBFNN) { if (k + 1 < N) rbfnn_update(inst, k + 1); }
                else ilc_update(inst, k);
            }
            if (i == P) {
                if (S.method == M_RBFNN) rbfnn_update(inst, 0);
                if (S.method == M_RBFNN && S.PQ > 0) { S.phase = PH_QFWD; S.cursor = 0; }
                else finish_work(inst);
            } else {
                S.cursor--;
            }
        } else if (S.phase == PH_QFWD) {   /* Q's forward pass over the extended correction */
            int64_t m = S.cursor;
            double x = correction_ext(inst, m);
            if (m == 0) { S.zq[0] = S.qzi[0] * x; S.zq[1] = S.qzi[1] * x; }
            B->q[m] = qsection(inst, x, S.zq);
            if (++S.cursor == N + 2 * S.PQ) { S.phase = PH_QBWD; S.cursor = N + 2 * S.PQ - 1; }
        } else {   /* PH_QBWD: Q's backward pass, from ext index N + 2 PQ - 1 down to PQ, setting the points */
            int64_t i = S.cursor;
            double *q = B->q;
            if (i == N + 2 * S.PQ - 1) { S.zq[0] = S.qzi[0] * q[i]; S.zq[1] = S.qzi[1] * q[i]; }
            q[i] = qsection(inst, q[i], S.zq);
            int64_t k = i - S.PQ;
            if (k >= 0 && k < N) set_point(inst, k, q[i]);
            if (i == S.PQ) finish_work(inst);
            else S.cursor--;
        }
        if (budget > 0) budget--;
    }
    return NULL;
}

/* ---------------------------------------------------------------- outputs */

static void outputs(Instance *inst) {
    double xr, uff;
    int64_t k = S.pos < S.N ? S.pos : 0;
    if (S.pos >= S.N) {   /* the gap: back from the last x_r played to its first, minimum jerk (continuous.py) */
        double s = (double)(S.pos - S.N + 1) / (double)(S.gap + 1);
        xr = S.ret_from + (S.hold_x - S.ret_from) * s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
        uff = S.hold_u;
    }
    else if (S.method == M_ILC_UFF) { xr = B->xinit[k]; uff = B->cmd[S.play][k]; }
    else { xr = B->cmd[S.play][k]; uff = 0.0; }
    V(inst, x_r) = xr / S.scale;
    if (S.input_mode && S.need_fit && !S.has_init_table && S.pos < S.N) V(inst, x_r) = V(inst, x_d);
    V(inst, u_ff) = uff;
    V(inst, repetition) = (double)S.rep;
    V(inst, e_rms_last) = S.e_rms_last / S.scale;
    V(inst, stopped) = S.stopped;
    V(inst, best_repetition) = (double)S.best_rep;
}

void model_input_set(Instance *inst, unsigned vr) {
    if (vr == VR_x_d && S.ready && S.input_mode && S.need_fit && !S.has_init_table && S.pos < S.N)
        V(inst, x_r) = V(inst, x_d);   /* the first repetition plays x_init = x_d as it comes */
}

/* ---------------------------------------------------------------- parameters */

static uint64_t checksum(const double *x, int64_t n) {   /* FNV-1a over the doubles' bytes */
    uint64_t h = 1469598103934665603ull;
    const unsigned char *p = (const unsigned char *)x;
    for (size_t i = 0; i < (size_t)n * sizeof(double); i++) { h ^= p[i]; h *= 1099511628211ull; }
    return h;
}

double model_sample_time(const Instance *inst) {
    double ts = inst->s.values[VR_Ts];
    return ts > 0 ? ts : 1e-4;
}

void model_start(Instance *inst) { memset(&S, 0, sizeof S); }

#define BAD(...) do { snprintf(inst->message, sizeof inst->message, __VA_ARGS__); goto fail; } while (0)

static int positive(double v) { return isfinite(v) && v > 0; }

const char *model_prepare(Instance *inst) {
    if (S.ready) return NULL;      /* a tunable parameter (learning) changed: read where it is used */
    Column xdc = { 0 }, xic = { 0 };
    S.ts = V(inst, Ts);
    S.scale = V(inst, scale);
    S.method = (int)V(inst, method);
    if (!positive(S.ts)) BAD("Ts = %g: must be a positive sample time in s", S.ts);
    if (!positive(S.scale)) BAD("scale = %g: must be positive (um per unit of the position signals)", S.scale);
    double nyq = 0.5 / S.ts;
    if (S.method == M_RBFNN) {
        if (!positive(V(inst, alpha)) || !positive(V(inst, K)) || !positive(V(inst, width)))
            BAD("alpha = %g, K = %g, width = %g: all must be positive (RBFNN)", V(inst, alpha), V(inst, K), V(inst, width));
        if (!(V(inst, gain) >= 0) || !(V(inst, Q) >= 0) || !(V(inst, spacing) >= 0) || !(V(inst, init_rate) > 0)
            || !(V(inst, init_tol) >= 0))
            BAD("gain = %g, Q = %g, spacing = %g, init_rate = %g, init_tol = %g: must not be negative (init_rate > 0)",
                V(inst, gain), V(inst, Q), V(inst, spacing), V(inst, init_rate), V(inst, init_tol));
        if (!(V(inst, cutoff) >= 0) || V(inst, cutoff) >= nyq)
            BAD("cutoff = %g Hz: must be >= 0 (0: no filter) and below the Nyquist frequency %g Hz", V(inst, cutoff), nyq);
        if (!(V(inst, q_cutoff) >= 0) || V(inst, q_cutoff) >= nyq)
            BAD("q_cutoff = %g Hz: must be >= 0 (0: no filter) and below the Nyquist frequency %g Hz", V(inst, q_cutoff),
                nyq);
        if (V(inst, Q) == 0 && (V(inst, K) != 0.04 || (int)V(inst, nodes) != 3 || V(inst, spacing) != 0.05
                                || V(inst, width) != 0.05))
            BAD("K = %g, nodes = %d, spacing = %g, width = %g: with Q = 0 the learning gain is `gain` and these change "
                "nothing (with fixed Z_k the update is x_r -= gain (e + e'/alpha)); set Q to give the gain the paper's "
                "way, or leave them at 0.04, 3, 0.05, 0.05", V(inst, K), (int)V(inst, nodes), V(inst, spacing),
                V(inst, width));
    } else {
        if (!(V(inst, ilc_gain) >= 0) || !(V(inst, error_to_volts) >= 0))
            BAD("ilc_gain = %g, error_to_volts = %g: must not be negative", V(inst, ilc_gain), V(inst, error_to_volts));
        if (!(V(inst, ilc_q_cutoff) >= 0) || V(inst, ilc_q_cutoff) >= nyq)
            BAD("ilc_q_cutoff = %g Hz: must be >= 0 (0: no filter) and below the Nyquist frequency %g Hz",
                V(inst, ilc_q_cutoff), nyq);
    }
    if (!(V(inst, growth) >= 1)) BAD("growth = %g: must be >= 1", V(inst, growth));
    if (!(V(inst, drift) >= 1)) BAD("drift = %g: must be >= 1", V(inst, drift));
    S.nodes = S.method == M_RBFNN ? (int)V(inst, nodes) : 0;
    S.lead = S.method == M_RBFNN ? 0 : (int64_t)V(inst, ilc_lead);
    S.gap = (int64_t)V(inst, gap);
    double fc = S.method == M_RBFNN ? V(inst, cutoff) : V(inst, ilc_q_cutoff);
    S.P = fc > 0 ? 9 : 0;    /* scipy: padlen = 3 * (2 * sections + 1) = 9 for one section with b2, a2 != 0 */
    if (fc > 0) {
        butter2(inst, fc, S.b, S.a, S.zi);
        if (!(S.b[2] != 0 && S.a[2] != 0)) BAD("filter cut-off %g Hz gives a degenerate section", fc);
    }
    double fq = S.method == M_RBFNN ? V(inst, q_cutoff) : 0.0;
    S.PQ = fq > 0 ? 9 : 0;
    if (fq > 0) {
        butter2(inst, fq, S.qb, S.qa, S.qzi);
        if (!(S.qb[2] != 0 && S.qa[2] != 0)) BAD("q_cutoff %g Hz gives a degenerate section", fq);
    }

    int r = table_read(inst, XD_FILE, &xdc);
    if (r < 0) goto fail;
    S.input_mode = r == 0;
    int64_t period = (int64_t)V(inst, period);
    if (S.input_mode && period == 0)
        BAD("period = 0 and no resources/%s: give the samples per repetition (period) or an x_d table", XD_FILE);
    if (!S.input_mode && period != 0 && period != (int64_t)xdc.n)
        BAD("period = %lld, but resources/%s has %zu rows", (long long)period, XD_FILE, xdc.n);
    S.N = S.input_mode ? period : (int64_t)xdc.n;
    int64_t nmin = S.P > 0 || S.PQ > 0 ? 10 : 3;
    if (S.N < nmin) BAD("period %lld: at least %lld samples per repetition are needed%s", (long long)S.N, (long long)nmin,
                        nmin > 3 ? " (the zero-phase filter pads 9 samples at each end)" : "");
    if (S.lead >= S.N) BAD("ilc_lead = %lld: must be below the period (%lld)", (long long)S.lead, (long long)S.N);
    r = table_read(inst, XINIT_FILE, &xic);
    if (r < 0) goto fail;
    S.has_init_table = r == 1;
    if (S.has_init_table && (int64_t)xic.n != S.N)
        BAD("resources/%s has %zu rows, the period is %lld samples", XINIT_FILE, xic.n, (long long)S.N);

    const char *err = buffers_alloc(inst, S.N, S.P, S.PQ, S.nodes);
    if (err) { if (err != inst->message) snprintf(inst->message, sizeof inst->message, "%s", err); goto fail; }
    for (int64_t k = 0; k < S.N; k++) {
        if (!S.input_mode) B->xd[k] = xdc.v[k] * S.scale;
        if (S.has_init_table) B->xinit[k] = xic.v[k] * S.scale;
        else if (!S.input_mode) B->xinit[k] = B->xd[k];
    }
    free(xdc.t); free(xdc.v); free(xic.t); free(xic.v);
    xdc.t = xdc.v = xic.t = xic.v = NULL;

    if (S.method == M_RBFNN) {
        double s2 = 0.0, w = V(inst, width);
        for (int j = 0; j < S.nodes; j++) {
            double o = offset_of(inst, j), a = exp(-(o * o) / (2 * (w * w)));
            s2 += a * a;
        }
        double alpha = V(inst, alpha), K = V(inst, K);
        S.Q = V(inst, Q) > 0 ? V(inst, Q) : V(inst, gain) / (alpha * alpha * K * s2);
        S.c_update = -alpha * K * S.Q;
        double L = alpha * alpha * K * S.Q * s2;
        if (!(L > 0 && L < 2))
            logf_(inst, RS_WARNING, "RBFNN learning gain alpha^2 K Q |S|^2 = %.3g is outside (0, 2): the update "
                  "cannot converge (Section 4.4)", L);
    }
    S.play = 0; S.best = -1; S.next = 0;
    S.phase = PH_IDLE;
    S.need_fit = S.input_mode;
    S.check_xd = !S.input_mode;
    if (!S.input_mode) {
        S.checksum = checksum(B->xd, S.N);
        if (S.method == M_RBFNN) {       /* RbfnnLearner.start: features, then the fit to x_init */
            S.xd_min = S.xd_max = B->xd[0];
            S.tgt_max = 0;
            for (int64_t k = 0; k < S.N; k++) {
                if (B->xd[k] < S.xd_min) S.xd_min = B->xd[k];
                if (B->xd[k] > S.xd_max) S.xd_max = B->xd[k];
                if (fabs(B->xinit[k]) > S.tgt_max) S.tgt_max = fabs(B->xinit[k]);
                double v = k == 0 ? (B->xd[1] - B->xd[0]) / S.ts : k == S.N - 1 ? (B->xd[k] - B->xd[k - 1]) / S.ts
                         : (B->xd[k + 1] - B->xd[k - 1]) / (2. * S.ts);
                if (fabs(v) > S.vel_max) S.vel_max = fabs(v);
            }
            S.fit_thr = V(inst, init_tol) * (S.tgt_max > 1.0 ? S.tgt_max : 1.0);
            S.phase = PH_FIT1; S.cursor = 0; S.fit_E = 0; S.update = 0; S.next = 0;
            if ((err = work(inst, -1)) != NULL) goto fail;
        } else if (S.method == M_ILC_XR) {   /* IlcLearner.start: x_r = x_init; u_ff = 0 (buffers start at 0) */
            memcpy(B->cmd[0], B->xinit, (size_t)S.N * sizeof(double));
        }
    } else if (S.has_init_table && S.method != M_ILC_UFF) {
        memcpy(B->cmd[0], B->xinit, (size_t)S.N * sizeof(double));
    }
    S.ready = 1;
    return NULL;
fail:
    free(xdc.t); free(xdc.v); free(xic.t); free(xic.v);
    return inst->message;
}

/* ---------------------------------------------------------------- state file */

typedef struct {
    char magic[8];
    uint32_t endian, version;
    int32_t method, nodes;
    int64_t N;
    uint64_t checksum;
    int64_t rep, best_rep;
    int32_t stopped, n_hist, has_best, init_epochs;
    double e_rms_last, best_e, level_min;
    double hist[MAX_PATIENCE + 1];
} FileHeader;

static const char *state_load(Instance *inst, const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) {
        logf_(inst, RS_OK, "state_file %s does not exist yet: starting from x_init", path);
        return NULL;
    }
    FileHeader h;
    int64_t N = S.N;
    size_t nn = (size_t)N * (size_t)S.nodes;
    double *tmp = NULL;
    if (fread(&h, sizeof h, 1, f) != 1 || memcmp(h.magic, STATE_MAGIC, 8) != 0)
        BAD("state_file %s is not a ReferenceLearner state file", path);
    if (h.endian != 0x01020304u || h.version != STATE_VERSION)
        BAD("state_file %s was written by another platform or format version (%u)", path, h.version);
    if (h.method != S.method) BAD("state_file %s was written with method %d, this instance has method %d", path, h.method, S.method);
    if (h.N != N) BAD("state_file %s is for a period of %lld samples, this instance has %lld", path, (long long)h.N, (long long)N);
    if (h.nodes != S.nodes) BAD("state_file %s has %d nodes per point, this instance %d", path, h.nodes, S.nodes);
    if (!S.input_mode && h.checksum != S.checksum)
        BAD("state_file %s was learned for another trajectory (x_d checksum %016llx, resources/%s gives %016llx)",
            path, (unsigned long long)h.checksum, XD_FILE, (unsigned long long)S.checksum);
    if (h.n_hist < 0 || h.n_hist > MAX_PATIENCE + 1) BAD("state_file %s is damaged (guard history)", path);
    /* x_d, x_init, the played command, the best command, W, S */
    size_t total = 4 * (size_t)N + 2 * nn;
    tmp = (double *)malloc(total * sizeof(double));
    if (!tmp) BAD("out of memory reading state_file %s", path);
    if (fread(tmp, sizeof(double), total, f) != total) BAD("state_file %s is truncated", path);
    char extra;
    if (fread(&extra, 1, 1, f) != 0) BAD("state_file %s is longer than a state for this period", path);
    if (checksum(tmp, N) != h.checksum) BAD("state_file %s is damaged (x_d checksum)", path);
    fclose(f);
    f = NULL;
    memcpy(B->xd, tmp, (size_t)N * sizeof(double));
    memcpy(B->xinit, tmp + N, (size_t)N * sizeof(double));
    memcpy(B->cmd[0], tmp + 2 * N, (size_t)N * sizeof(double));
    memcpy(B->cmd[1], tmp + 3 * N, (size_t)N * sizeof(double));
    memcpy(B->W, tmp + 4 * N, nn * sizeof(double));
    memcpy(B->Sa, tmp + 4 * N + nn, nn * sizeof(double));
    free(tmp);
    S.checksum = h.checksum;
    S.rep = h.rep; S.best_rep = h.best_rep; S.stopped = h.stopped;
    S.n_hist = h.n_hist; S.init_epochs = h.init_epochs;
    S.e_rms_last = h.e_rms_last; S.best_e = h.best_e; S.level_min = h.level_min;
    memcpy(S.hist, h.hist, sizeof S.hist);
    S.play = 0;
    S.best = h.has_best ? 1 : -1;
    if (S.stopped && h.has_best) S.play = 1;
    S.need_fit = 0;
    S.check_xd = 1;
    S.xd_min = S.xd_max = B->xd[0];
    for (int64_t k = 1; k < N; k++) {
        if (B->xd[k] < S.xd_min) S.xd_min = B->xd[k];
        if (B->xd[k] > S.xd_max) S.xd_max = B->xd[k];
    }
    logf_(inst, RS_OK, "state_file %s: continuing after repetition %lld", path, (long long)S.rep);
    return NULL;
fail:
    if (f) fclose(f);
    free(tmp);
    return inst->message;
}

static const char *state_save(Instance *inst, const char *path) {
    FileHeader h;
    memset(&h, 0, sizeof h);
    memcpy(h.magic, STATE_MAGIC, 8);
    h.endian = 0x01020304u; h.version = STATE_VERSION;
    h.method = S.method; h.nodes = S.nodes; h.N = S.N; h.checksum = S.checksum;
    h.rep = S.rep; h.best_rep = S.best_rep; h.stopped = S.stopped; h.n_hist = S.n_hist;
    h.has_best = S.best >= 0; h.init_epochs = S.init_epochs;
    h.e_rms_last = S.e_rms_last; h.best_e = S.best_e; h.level_min = S.level_min;
    memcpy(h.hist, S.hist, sizeof h.hist);
    size_t N = (size_t)S.N, nn = N * (size_t)S.nodes;
    const double *best = S.best >= 0 ? B->cmd[S.best] : B->cmd[S.play];
    char tmp[4200];
    snprintf(tmp, sizeof tmp, "%s.part", path);
    FILE *f = fopen(tmp, "wb");
    if (!f) BAD("cannot write state_file %s", tmp);
    int ok = fwrite(&h, sizeof h, 1, f) == 1
          && fwrite(B->xd, sizeof(double), N, f) == N && fwrite(B->xinit, sizeof(double), N, f) == N
          && fwrite(B->cmd[S.play], sizeof(double), N, f) == N && fwrite(best, sizeof(double), N, f) == N
          && fwrite(B->W, sizeof(double), nn, f) == nn && fwrite(B->Sa, sizeof(double), nn, f) == nn;
    if (fclose(f) != 0) ok = 0;
    if (!ok) { remove(tmp); BAD("cannot write state_file %s (disk full?)", tmp); }
    remove(path);      /* rename does not replace on Windows */
    if (rename(tmp, path) != 0) { remove(tmp); BAD("cannot rename %s to %s", tmp, path); }
    return NULL;
fail:
    return inst->message;
}

const char *model_initialize(Instance *inst) {
    const char *path = STR(inst, state_file);
    if (path[0]) {
        const char *err = state_load(inst, path);
        if (err) return err;
    }
    S.pos = 0;
    outputs(inst);
    if (S.input_mode && S.need_fit && !S.has_init_table) V(inst, x_r) = V(inst, x_d);
    return NULL;
}

const char *model_terminate(Instance *inst) {
    const char *path = STR(inst, state_file);
    if (!S.ready || !path[0]) return NULL;
    if (S.need_fit && S.rep == 0) return NULL;     /* input mode before the first repetition ended: nothing learned */
    const char *err = work(inst, -1);              /* an update still running in the gap: finish it */
    if (err) return err;
    if (S.need_fit) return NULL;
    return state_save(inst, path);
}

/* ---------------------------------------------------------------- one sample */

static void guard_push(Instance *inst, double e) {
    int cap = (int)V(inst, patience) + 1;
    if (S.n_hist == cap) { memmove(S.hist, S.hist + 1, (size_t)(cap - 1) * sizeof(double)); S.n_hist--; }
    S.hist[S.n_hist++] = e;
}

/* DivergenceGuard.check: 1 (and a log message) when learning must stop. */
static int guard_stop(Instance *inst, int64_t j, double e) {
    int p = (int)V(inst, patience);
    if (!isfinite(e)) {
        logf_(inst, RS_WARNING, "learning stopped: e_rms is %g at repetition %lld; kept the reference of repetition %lld",
              e, (long long)j, (long long)S.best_rep);
        return 1;
    }
    guard_push(inst, e);
    int grew = S.n_hist == p + 1;
    for (int i = 1; grew && i <= p; i++)
        if (!(S.hist[i] > S.hist[i - 1] * V(inst, growth))) grew = 0;
    if (grew) {
        logf_(inst, RS_WARNING, "learning stopped: e_rms grew for %d repetitions in a row, to %.4g um at repetition "
              "%lld: the learning gain is too large for this loop; kept the reference of repetition %lld (e_rms %.4g um)",
              p, e, (long long)j, (long long)S.best_rep, S.best_e);
        return 1;
    }
    /* the drift rule: the level (median of the last `patience` e_rms) more than `drift` above its lowest */
    if (S.n_hist < p) return 0;
    double w[MAX_PATIENCE + 1];
    memcpy(w, S.hist + (S.n_hist - p), (size_t)p * sizeof(double));
    for (int i = 1; i < p; i++)            /* insertion sort of at most 64 values */
        for (int k = i; k > 0 && w[k - 1] > w[k]; k--) { double t = w[k]; w[k] = w[k - 1]; w[k - 1] = t; }
    double level = p % 2 ? w[p / 2] : (w[p / 2 - 1] + w[p / 2]) / 2;   /* statistics.median */
    if (!(S.level_min > 0) || level < S.level_min) S.level_min = level;
    if (level > V(inst, drift) * S.level_min) {
        logf_(inst, RS_WARNING, "learning stopped: e_rms drifted: its median over the last %d repetitions, %.4g um at "
              "repetition %lld, is %.3g times its lowest (%.4g um): the law is not robust on this loop (q_cutoff, or a "
              "smaller gain); kept the reference of repetition %lld (e_rms %.4g um)", p, level, (long long)j,
              level / S.level_min, S.level_min, (long long)S.best_rep, S.best_e);
        return 1;
    }
    return 0;
}

static const char *end_of_repetition(Instance *inst) {
    int64_t N = S.N, j = S.rep + 1;
    double e_rms = sqrt(S.sum_e2 / (double)N);
    S.rep = j;
    S.e_rms_last = e_rms;
    int new_best = S.best < 0 || e_rms < S.best_e;
    if (new_best) { S.best_rep = j; S.best_e = e_rms; }
    S.hold_x = S.method == M_ILC_UFF ? B->xinit[0] : B->cmd[S.play][0];
    S.hold_u = S.method == M_ILC_UFF ? B->cmd[S.play][0] : 0.0;
    S.ret_from = S.method == M_ILC_UFF ? B->xinit[N - 1] : B->cmd[S.play][N - 1];
    if (S.input_mode && S.need_fit) {
        S.checksum = checksum(B->xd, N);
        S.check_xd = 1;
        if (!S.has_init_table) { S.tgt_max = S.xd_max > -S.xd_min ? S.xd_max : -S.xd_min; }
        S.fit_thr = V(inst, init_tol) * (S.tgt_max > 1.0 ? S.tgt_max : 1.0);
        S.vel_max = fmax(S.vel_max, fabs((B->xd[N - 1] - B->xd[N - 2]) / S.ts));
    }
    int stop = 0;
    if (S.learn_rep) {
        stop = guard_stop(inst, j, e_rms);
        if (stop) S.stopped = 1;
    }
    S.update = S.learn_rep && !stop;
    int fit = S.input_mode && S.need_fit && S.method == M_RBFNN;
    if (S.input_mode && S.need_fit && S.method != M_RBFNN) S.need_fit = 0;   /* ILC: x_init was recorded */
    if (new_best) {                /* keep what was played; the update goes to the other buffer */
        S.next = 1 - S.play;
        S.best = S.play;
    } else {
        S.next = S.play == S.best ? 1 - S.play : S.play;
    }
    if (stop) { S.play = S.best; S.phase = PH_IDLE; return NULL; }
    if (S.update) forward_push(inst, N);
    if (!S.update && !fit) { S.phase = PH_IDLE; return NULL; }
    if (fit) { S.phase = PH_FIT1; S.cursor = 0; S.fit_E = 0; }
    else { S.phase = PH_SWEEP; S.cursor = N + 2 * S.P - 1; }
    int64_t steps = S.gap >= 2 ? S.gap - 1 : S.gap;
    if (steps == 0) return work(inst, -1);
    int64_t u = units_total(inst);
    S.chunk = (u + steps - 1) / steps;
    if (S.chunk < 1) S.chunk = 1;
    return NULL;
}

const char *model_sample(Instance *inst) {
    int64_t N = S.N;
    const char *err = NULL;
    if (S.pos < N) {
        int64_t k = S.pos;
        if (k == 0) {
            S.sum_e2 = 0;
            S.pushed = 0;
            S.learn_rep = V(inst, learning) != 0 && !S.stopped && S.rep + 1 >= (int64_t)V(inst, start_repetition);
        }
        double xd_in = V(inst, x_d) * S.scale;
        if (S.input_mode && S.need_fit) {
            B->xd[k] = xd_in;
            if (!S.has_init_table) {
                B->xinit[k] = xd_in;
                if (S.method != M_ILC_UFF) B->cmd[S.play][k] = xd_in;
            } else if (fabs(B->xinit[k]) > S.tgt_max) {
                S.tgt_max = fabs(B->xinit[k]);
            }
            if (k == 0) { S.xd_min = S.xd_max = xd_in; S.vel_max = 0; }
            if (xd_in < S.xd_min) S.xd_min = xd_in;
            if (xd_in > S.xd_max) S.xd_max = xd_in;
            if (k == 1) S.vel_max = fabs((B->xd[1] - B->xd[0]) / S.ts);
            if (k >= 2) S.vel_max = fmax(S.vel_max, fabs((B->xd[k] - B->xd[k - 2]) / (2. * S.ts)));
        } else if (S.input_mode && S.check_xd) {
            double tol = 1e-6 * (S.xd_max - S.xd_min) + 1e-9 * fmax(1.0, fabs(B->xd[k]));
            if (!(fabs(xd_in - B->xd[k]) <= tol)) {
                snprintf(inst->message, sizeof inst->message, "the x_d input is %.12g at sample %lld of repetition %lld, "
                         "the x_d learned for is %.12g (host unit): the task must repeat exactly", xd_in / S.scale,
                         (long long)k, (long long)(S.rep + 1), B->xd[k] / S.scale);
                return inst->message;
            }
        }
        double e = V(inst, x) * S.scale - B->xd[k];
        B->e[k] = e;
        S.sum_e2 += e * e;
        if (S.learn_rep && k < N - 1) forward_push(inst, signal_ready(inst, k + 1));
        S.pos++;
        if (k == N - 1) err = end_of_repetition(inst);
    } else {
        err = work(inst, S.chunk);
        S.pos++;
    }
    if (S.pos == N + S.gap) S.pos = 0;
    if (!err) outputs(inst);
    return err;
}

/* ---------------------------------------------------------------- FMU state */

size_t model_extra_size(const Instance *inst) {
    return S.ready && inst->data ? B->count * sizeof(double) : 0;
}

void model_extra_save(const Instance *inst, unsigned char *dst) {
    memcpy(dst, B->mem, B->count * sizeof(double));
}

const char *model_extra_load(Instance *inst, const unsigned char *src, size_t size) {
    if (!S.ready) return NULL;    /* a state from before initialisation: the buffers are set up again there */
    size_t need = layout_count(S.N, S.P, S.PQ, S.nodes) * sizeof(double);
    if (!inst->data || B->N != S.N || B->P != S.P || B->PQ != S.PQ || B->nodes != S.nodes || size != need
        || B->count * sizeof(double) != need) {
        snprintf(inst->message, sizeof inst->message, "the FMU state is for a period of %lld samples (%zu bytes of "
                 "learner state), this instance has %lld", (long long)S.N, size, inst->data ? (long long)B->N : 0LL);
        return inst->message;
    }
    memcpy(B->mem, src, need);
    return NULL;
}
