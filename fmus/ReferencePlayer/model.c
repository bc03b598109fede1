/* ReferencePlayer: outputs x_r(t) and u_ff(t) from the table resources/reference.csv.
 *
 * The table is a CSV file: one header line (time,x_r,u_ff), then one row per sample,
 * uniformly spaced in time; lines starting with '#' are comments. The FMU's sample time
 * is the table's time step. Sample and hold: at t_k = t_0 + k Ts the outputs are row k
 * (the last row after the table's end) and they stay there until t_k+1. Stepped by a
 * master that holds inputs over [t_k, t_k+1) and reads outputs at t_k (ours, libcosim,
 * fmpy), the plant connected to x_r receives row k during the step from t_k: exactly
 * the sequence the learning run fed it.
 *
 * repeat = 1 plays the table periodically, as a stage never reset runs a task again and again: after
 * the last row, `gap` samples in which x_r moves back to the first row's along the minimum-jerk path
 * of reflearn.continuous.return_move (u_ff holds the first row's), then row 0 again. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "instance.h"

#define TABLE_FILE "reference.csv"
#define DEFAULT_TS 1e-4
#define S (inst->s.model)

typedef struct { size_t n; double *t, *x_r, *u_ff; } Table;

static void table_free(void *p) {
    Table *tb = (Table *)p;
    if (!tb) return;
    free(tb->t);
    free(tb->x_r);
    free(tb->u_ff);
    free(tb);
}

static int table_push(Table *tb, size_t *cap, double t, double x, double u) {
    if (tb->n == *cap) {
        size_t c = *cap ? 2 * *cap : 4096;
        double *a = realloc(tb->t, c * sizeof *a), *b, *d;
        if (!a) return 1;
        tb->t = a;
        if (!(b = realloc(tb->x_r, c * sizeof *b))) return 1;
        tb->x_r = b;
        if (!(d = realloc(tb->u_ff, c * sizeof *d))) return 1;
        tb->u_ff = d;
        *cap = c;
    }
    tb->t[tb->n] = t;
    tb->x_r[tb->n] = x;
    tb->u_ff[tb->n] = u;
    tb->n++;
    return 0;
}

/* Read and check the table; NULL and a message in inst->message on failure. */
static Table *table_read(Instance *inst) {
    char path[sizeof inst->resources + sizeof TABLE_FILE];
    FILE *f = resource_open(inst, TABLE_FILE, "r", "the reference table", "this FMU is the template: "
                            "`reflearn export RUN --reference fmu` adds a table", path, sizeof path);
    if (!f) return NULL;
    Table *tb = calloc(1, sizeof *tb);
    size_t cap = 0, line_no = 0;
    int header = 1, bad = 0;
    char line[512];
    while (tb && !bad && fgets(line, sizeof line, f)) {
        line_no++;
        char *p = line;
        while (*p == ' ' || *p == '\t') p++;
        if (*p == '#' || *p == '\n' || *p == '\r' || *p == '\0') continue;
        if (header) { header = 0; continue; }   /* time,x_r,u_ff */
        double v[3];
        for (int i = 0; i < 3 && !bad; i++) {
            char *end;
            v[i] = strtod(p, &end);
            if (end == p || !isfinite(v[i])) bad = 1;
            p = end;
            while (*p == ' ' || *p == '\t') p++;
            if (i < 2) { if (*p == ',') p++; else bad = 1; }
        }
        if (bad) snprintf(inst->message, sizeof inst->message, "%s, line %zu: expected three numbers time,x_r,u_ff", path, line_no);
        else if (table_push(tb, &cap, v[0], v[1], v[2])) { bad = 1; snprintf(inst->message, sizeof inst->message, "out of memory"); }
    }
    fclose(f);
    if (!tb) { snprintf(inst->message, sizeof inst->message, "out of memory"); return NULL; }
    if (!bad && tb->n < 2) {
        bad = 1;
        snprintf(inst->message, sizeof inst->message, "%s: needs at least two rows, has %zu", path, tb->n);
    }
    if (!bad) {   /* uniform time steps: the sample time is the table's */
        double ts = (tb->t[tb->n - 1] - tb->t[0]) / (double)(tb->n - 1);
        for (size_t i = 0; i < tb->n && !bad; i++) {
            double expect = tb->t[0] + (double)i * ts;
            if (!(ts > 0) || fabs(tb->t[i] - expect) > 1e-6 * ts + 1e-12 * fabs(expect)) {
                bad = 1;
                snprintf(inst->message, sizeof inst->message, "%s: row %zu is at t = %.12g s, expected %.12g s "
                         "(the time column must be uniformly spaced)", path, i + 1, tb->t[i], expect);
            }
        }
    }
    if (bad) { table_free(tb); return NULL; }
    return tb;
}

double model_sample_time(const Instance *inst) { return S.ts > 0 ? S.ts : DEFAULT_TS; }

void model_start(Instance *inst) { S.ts = 0; }

const char *model_prepare(Instance *inst) {
    if (!inst->data) {
        inst->data = table_read(inst);
        if (!inst->data) return inst->message;
        inst->data_free = table_free;
    }
    const Table *tb = (const Table *)inst->data;
    S.ts = (tb->t[tb->n - 1] - tb->t[0]) / (double)(tb->n - 1);
    return NULL;
}

/* Sample and hold: the row of the last table time <= t (clamped to the table, or, with repeat,
 * the sample of t's place in the period of n rows and the gap). */
static void publish(Instance *inst, double t) {
    const Table *tb = (const Table *)inst->data;
    double k = floor((t - tb->t[0]) / S.ts + 1e-6);
    double n = (double)tb->n, gap = (double)V(inst, gap);
    if (V(inst, repeat) && k > 0) k = fmod(k, n + gap);
    if (k >= n && V(inst, repeat)) {      /* the move back: sample i = 1..gap of gap + 1 */
        double s = (k - n + 1) / (gap + 1);
        double from = tb->x_r[tb->n - 1], to = tb->x_r[0];
        V(inst, x_r) = from + (to - from) * (s * s * s * (10.0 - 15.0 * s + 6.0 * s * s));
        V(inst, u_ff) = tb->u_ff[0];
        return;
    }
    size_t i = k <= 0 ? 0 : (k >= n - 1 ? tb->n - 1 : (size_t)k);
    V(inst, x_r) = tb->x_r[i];
    V(inst, u_ff) = tb->u_ff[i];
}

const char *model_initialize(Instance *inst) { publish(inst, current_time(inst)); return NULL; }

/* Advance from t_k to t_k+1 (current_time is still t_k here). */
const char *model_sample(Instance *inst) { publish(inst, current_time(inst) + S.ts); return NULL; }
