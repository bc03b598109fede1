#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "instance.h"

static const char *state_name(InstanceState s) {
    switch (s) {
    case ST_INSTANTIATED: return "instantiated";
    case ST_INITIALIZATION: return "initialization mode";
    case ST_STEP: return "step mode";
    case ST_TERMINATED: return "terminated";
    case ST_ERROR: return "error";
    default: return "unknown";
    }
}

void logf_(Instance *inst, Status st, const char *fmt, ...) {
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (inst->log && (inst->logging_on || st != RS_OK))
        inst->log(inst, st, st == RS_ERROR ? "logStatusError" : "logEvents", msg);
}

Instance *instance_new(const char *name, LogFn log, void *env, int logging_on) {
    Instance *inst = (Instance *)calloc(1, sizeof(Instance));
    if (!inst) return NULL;
    snprintf(inst->instance_name, sizeof inst->instance_name, "%s", name ? name : "");
    inst->log = log;
    inst->env = env;
    inst->logging_on = logging_on;
    instance_reset(inst);
    return inst;
}

void instance_free(Instance *inst) {
    if (!inst) return;
    if (inst->data && inst->data_free) inst->data_free(inst->data);
    for (int i = 0; i < N_VARS; i++) free(inst->strings[i]);
    free(inst);
}

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

void instance_set_resources(Instance *inst, const char *location) {
    inst->resources[0] = '\0';
    if (!location || !*location) return;
    const char *p = location;
    int uri = strncmp(p, "file:", 5) == 0;
    if (uri) {
        p += 5;
        if (strncmp(p, "///", 3) == 0) p += 2;                     /* file:///path */
        else if (strncmp(p, "//localhost/", 12) == 0) p += 11;     /* file://localhost/path */
        if (p[0] == '/' && p[1] && p[2] == ':') p++;               /* /C:/... on Windows */
    }
    size_t n = 0, cap = sizeof inst->resources - 2;
    for (; *p && n < cap; p++) {
        int hi, lo;
        if (uri && p[0] == '%' && (hi = hex_digit(p[1])) >= 0 && (lo = hex_digit(p[2])) >= 0) {
            inst->resources[n++] = (char)(hi * 16 + lo);
            p += 2;
        } else {
            inst->resources[n++] = *p;
        }
    }
    if (n > 0 && inst->resources[n - 1] != '/' && inst->resources[n - 1] != '\\') inst->resources[n++] = '/';
    inst->resources[n] = '\0';
}

Status instance_reset(Instance *inst) {
    memset(&inst->s, 0, sizeof inst->s);
    for (int i = 0; i < N_VARS; i++) {
        inst->s.values[i] = VARIABLES[i].start;
        free(inst->strings[i]);
        inst->strings[i] = NULL;
    }
    inst->s.state = ST_INSTANTIATED;
    inst->s.dirty = 1;
    model_start(inst);
    return instance_apply_start_values(inst);
}

static int parameter_named(const char *name) {
    for (int i = 1; i < N_VARS; i++)
        if (VARIABLES[i].name && VARIABLES[i].causality == CAUS_PARAMETER && strcmp(VARIABLES[i].name, name) == 0)
            return i;
    return -1;
}

/* One "NAME<TAB>VALUE" line of START_VALUES_FILE; 0, or -1 with inst->message set. */
static int apply_start_line(Instance *inst, char *line, const char *path, int n) {
    char *tab = strchr(line, '\t');
    if (!tab) {
        snprintf(inst->message, sizeof inst->message, "%s line %d: expected NAME<tab>VALUE", path, n);
        return -1;
    }
    *tab = '\0';
    const char *text = tab + 1;
    int vr = parameter_named(line);
    if (vr < 0) {
        snprintf(inst->message, sizeof inst->message, "%s line %d: %s is not a parameter of %s", path, n, line,
                 MODEL_IDENTIFIER_STRING);
        return -1;
    }
    Status st;
    if (VARIABLES[vr].type == TYPE_STRING) {
        st = set_string(inst, (unsigned)vr, text);
    } else {
        char *end;
        double value = strtod(text, &end);
        if (end == text || *end) {
            snprintf(inst->message, sizeof inst->message, "%s line %d: %s = '%s' is not a number", path, n, line, text);
            return -1;
        }
        st = set_value(inst, (unsigned)vr, VARIABLES[vr].type, value);   /* range-checked, logged */
    }
    if (st != RS_OK) {
        snprintf(inst->message, sizeof inst->message, "%s line %d: %s = %s refused", path, n, line, text);
        return -1;
    }
    return 0;
}

Status instance_apply_start_values(Instance *inst) {
    if (!inst->resources[0]) return RS_OK;
    char path[sizeof inst->resources + 32];
    snprintf(path, sizeof path, "%s%s", inst->resources, START_VALUES_FILE);
    FILE *f = fopen(path, "r");
    if (!f) return RS_OK;                      /* none: the compiled start values are the XML's */
    char line[4096];
    int n = 0, failed = 0;
    while (!failed && fgets(line, sizeof line, f)) {
        n++;
        size_t len = strlen(line);
        if (len == sizeof line - 1 && line[len - 1] != '\n' && !feof(f)) {
            snprintf(inst->message, sizeof inst->message, "%s line %d: longer than %d characters", path, n,
                     (int)sizeof line - 2);
            failed = 1;
            break;
        }
        while (len && (line[len - 1] == '\n' || line[len - 1] == '\r')) line[--len] = '\0';
        if (len) failed = apply_start_line(inst, line, path, n) != 0;
    }
    fclose(f);
    if (failed) {
        logf_(inst, RS_ERROR, "%s", inst->message);
        inst->s.state = ST_ERROR;
        return RS_ERROR;
    }
    return RS_OK;
}

int allowed(Instance *inst, const char *function, int states) {
    if (inst->s.state & states) return 0;
    logf_(inst, RS_ERROR, "%s must not be called in %s", function, state_name(inst->s.state));
    inst->s.state = ST_ERROR;
    return 1;
}

static const VarInfo *lookup(Instance *inst, unsigned vr, VarType type) {
    if (vr >= N_VARS || VARIABLES[vr].name == NULL) {
        logf_(inst, RS_ERROR, "unknown value reference %u", vr);
        return NULL;
    }
    if (VARIABLES[vr].type != type) {
        logf_(inst, RS_ERROR, "variable %s (value reference %u) is not of the requested type",
              VARIABLES[vr].name, vr);
        return NULL;
    }
    return &VARIABLES[vr];
}

double current_time(const Instance *inst) {
    return inst->s.start_time + (double)inst->s.sample * model_sample_time(inst);
}

double communication_time(const Instance *inst) { return inst->s.time; }

Status get_value(Instance *inst, unsigned vr, VarType type, double *value) {
    if (vr == VR_TIME) { *value = communication_time(inst); return RS_OK; }
    if (!lookup(inst, vr, type)) return RS_ERROR;
    *value = inst->s.values[vr] * VARIABLES[vr].scale;
    return RS_OK;
}

Status set_value(Instance *inst, unsigned vr, VarType type, double value) {
    const VarInfo *v = lookup(inst, vr, type);
    if (!v) return RS_ERROR;
    int init_or_before = inst->s.state & (ST_INSTANTIATED | ST_INITIALIZATION);
    int ok;
    switch (v->causality) {
    case CAUS_INPUT: ok = inst->s.state & (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP); break;
    case CAUS_PARAMETER: ok = init_or_before || (v->variability == VAR_TUNABLE && inst->s.state == ST_STEP); break;
    default: ok = 0;
    }
    if (!ok) {
        logf_(inst, RS_ERROR, "variable %s (causality %s, variability %s) cannot be set in %s",
              v->name, CAUSALITY_NAMES[v->causality], VARIABILITY_NAMES[v->variability],
              state_name(inst->s.state));
        return RS_ERROR;
    }
    if (isnan(value) || value < v->min || value > v->max) {
        logf_(inst, RS_ERROR, "%s = %g is outside its range [%g, %g]", v->name, value, v->min, v->max);
        return RS_ERROR;
    }
    if (type == TYPE_INT && value != floor(value)) {
        logf_(inst, RS_ERROR, "%s must be an integer, got %g", v->name, value);
        return RS_ERROR;
    }
    inst->s.values[vr] = value / v->scale;
    if (v->causality == CAUS_PARAMETER) inst->s.dirty = 1;
#ifdef MODEL_HOOKS
    if (v->causality == CAUS_INPUT) model_input_set(inst, vr);
#endif
    return RS_OK;
}

const char *string_value(const Instance *inst, unsigned vr) {
    if (vr >= N_VARS || VARIABLES[vr].type != TYPE_STRING) return "";
    if (inst->strings[vr]) return inst->strings[vr];
    return VARIABLES[vr].start_string ? VARIABLES[vr].start_string : "";
}

Status get_string(Instance *inst, unsigned vr, const char **value) {
    if (!lookup(inst, vr, TYPE_STRING)) return RS_ERROR;
    *value = string_value(inst, vr);
    return RS_OK;
}

Status set_string(Instance *inst, unsigned vr, const char *value) {
    const VarInfo *v = lookup(inst, vr, TYPE_STRING);
    if (!v) return RS_ERROR;
    int ok = (inst->s.state & (ST_INSTANTIATED | ST_INITIALIZATION)) ||
             (v->variability == VAR_TUNABLE && inst->s.state == ST_STEP);
    if (!ok) {
        logf_(inst, RS_ERROR, "variable %s (causality %s, variability %s) cannot be set in %s",
              v->name, CAUSALITY_NAMES[v->causality], VARIABILITY_NAMES[v->variability], state_name(inst->s.state));
        return RS_ERROR;
    }
    if (!value) value = "";
    size_t n = strlen(value) + 1;
    char *copy = (char *)malloc(n);
    if (!copy) { logf_(inst, RS_ERROR, "%s: out of memory", v->name); return RS_ERROR; }
    memcpy(copy, value, n);
    free(inst->strings[vr]);
    inst->strings[vr] = copy;
    inst->s.dirty = 1;
    return RS_OK;
}

static Status prepare(Instance *inst) {
    if (!inst->s.dirty) return RS_OK;
    const char *err = model_prepare(inst);
    if (err) {
        logf_(inst, RS_ERROR, "%s", err);
        inst->s.state = ST_ERROR;
        return RS_ERROR;
    }
    inst->s.dirty = 0;
    return RS_OK;
}

Status enter_initialization(Instance *inst, double start_time) {
    inst->s.start_time = start_time;
    inst->s.time = start_time;
    inst->s.sample = 0;
    inst->s.state = ST_INITIALIZATION;
    return RS_OK;
}

Status exit_initialization(Instance *inst) {
    if (prepare(inst) != RS_OK) return RS_ERROR;
    const char *err = model_initialize(inst);
    if (err) {
        logf_(inst, RS_ERROR, "%s", err);
        inst->s.state = ST_ERROR;
        return RS_ERROR;
    }
    inst->s.state = ST_STEP;
    return RS_OK;
}

Status do_step(Instance *inst, double t, double h) {
    double ts = model_sample_time(inst);
    double now = inst->s.time;
    if (fabs(t - now) > 1e-9 * fmax(1.0, fabs(now)) + 1e-3 * ts) {
        logf_(inst, RS_ERROR, "doStep at t = %.12g, but the FMU is at t = %.12g", t, now);
        return RS_ERROR;
    }
    if (!(h > 0) || !isfinite(h)) {
        logf_(inst, RS_ERROR, "communication step %.12g s: it must be > 0", h);
        return RS_ERROR;
    }
    if (prepare(inst) != RS_OK) return RS_ERROR;
    double end = t + h, tol = 1e-6 * ts;   /* a sample at end (within rounding) belongs to this step */
    while (current_time(inst) + ts <= end + tol) {
        const char *err = model_sample(inst);
        if (err) {
            logf_(inst, RS_ERROR, "t = %.9g s: %s", current_time(inst), err);
            inst->s.state = ST_ERROR;
            return RS_ERROR;
        }
        inst->s.sample++;
    }
    inst->s.time = end;
    return RS_OK;
}

Status terminate(Instance *inst) {
    inst->s.state = ST_TERMINATED;
#ifdef MODEL_HOOKS
    const char *err = model_terminate(inst);
    if (err) {
        logf_(inst, RS_ERROR, "%s", err);
        inst->s.state = ST_ERROR;
        return RS_ERROR;
    }
#endif
    return RS_OK;
}

/* A snapshot: the Snapshot, then `extra` bytes of the model's own state (MODEL_HOOKS). */
typedef struct {
    Snapshot s;
    size_t extra;
} Blob;

static size_t extra_size(const Instance *inst) {
#ifdef MODEL_HOOKS
    return model_extra_size(inst);
#else
    (void)inst;
    return 0;
#endif
}

void *state_get(Instance *inst, void *reuse) {
    size_t extra = extra_size(inst);
    Blob *b = (Blob *)reuse;
    if (!b || b->extra != extra) {
        Blob *n = (Blob *)realloc(b, sizeof(Blob) + extra);
        if (!n) { logf_(inst, RS_ERROR, "get FMU state: out of memory (%zu bytes)", sizeof(Blob) + extra); return NULL; }
        b = n;
    }
    b->s = inst->s;
    b->extra = extra;
#ifdef MODEL_HOOKS
    if (extra) model_extra_save(inst, (unsigned char *)(b + 1));
#endif
    return b;
}

Status state_set(Instance *inst, const void *state) {
    if (!state) { logf_(inst, RS_ERROR, "set FMU state: the state is NULL"); return RS_ERROR; }
    const Blob *b = (const Blob *)state;
#ifdef MODEL_HOOKS
    Snapshot keep = inst->s;
    inst->s = b->s;
    const char *err = model_extra_load(inst, (const unsigned char *)(b + 1), b->extra);
    if (err) {
        inst->s = keep;
        logf_(inst, RS_ERROR, "set FMU state: %s", err);
        return RS_ERROR;
    }
#else
    inst->s = b->s;
#endif
    return RS_OK;
}

void state_free(void *state) { free(state); }

size_t state_size(const void *state) {
    return state ? sizeof(Blob) + ((const Blob *)state)->extra : sizeof(Blob);
}

Status state_serialize(Instance *inst, const void *state, unsigned char *bytes, size_t size) {
    size_t need = state_size(state);
    if (!state || size < need) {
        logf_(inst, RS_ERROR, "serialize FMU state: buffer of %zu bytes, need %zu", size, need);
        return RS_ERROR;
    }
    memcpy(bytes, state, need);
    return RS_OK;
}

void *state_deserialize(Instance *inst, const unsigned char *bytes, size_t size) {
    Blob head;
    if (!bytes || size < sizeof(Blob)) {
        logf_(inst, RS_ERROR, "deserialize FMU state: %zu bytes, expected at least %zu", size, sizeof(Blob));
        return NULL;
    }
    memcpy(&head, bytes, sizeof head);
    if (size != sizeof(Blob) + head.extra) {
        logf_(inst, RS_ERROR, "deserialize FMU state: %zu bytes, expected %zu", size, sizeof(Blob) + head.extra);
        return NULL;
    }
    void *s = malloc(size);
    if (!s) { logf_(inst, RS_ERROR, "deserialize FMU state: out of memory (%zu bytes)", size); return NULL; }
    memcpy(s, bytes, size);
    return s;
}

FILE *resource_open(Instance *inst, const char *name, const char *mode, const char *what, const char *hint,
                    char *path, size_t size) {
    snprintf(path, size, "%s%s", inst->resources, name);
    if (!inst->resources[0]) {
        snprintf(inst->message, sizeof inst->message, "no resource location given at instantiation: cannot find %s", name);
        return NULL;
    }
    FILE *f = fopen(path, mode);
    if (!f) snprintf(inst->message, sizeof inst->message, "cannot open %s %s (%s)", what, path, hint);
    return f;
}
