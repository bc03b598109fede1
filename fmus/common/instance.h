/* The part of an FMU that does not depend on the FMI version: variable storage,
 * the calling-sequence state machine, range checks and logging.
 * Written once for every model under fmus/; a model provides model.c plus the
 * variables.h that `reflearn build` generates from its model.toml. */
#ifndef REFLEARN_INSTANCE_H
#define REFLEARN_INSTANCE_H

#include <stddef.h>
#include <stdio.h>
#include <stdint.h>
#include "variables.h"   /* generated: N_VARS, VR_*, VARIABLES[], ModelState via config.h */

/* Nothing declared here is exported from the binary, however it is compiled (fmpy compile
 * too): only the fmi2* / fmi3* functions are, so two of our FMUs in one process never mix. */
#if defined(__GNUC__) && !defined(_WIN32)
#pragma GCC visibility push(hidden)
#endif

typedef enum {
    ST_INSTANTIATED    = 1 << 0,
    ST_INITIALIZATION  = 1 << 1,
    ST_STEP            = 1 << 2,
    ST_TERMINATED      = 1 << 3,
    ST_ERROR           = 1 << 4,
    ST_ANY             = 0x1F
} InstanceState;

typedef enum { RS_OK = 0, RS_WARNING = 1, RS_ERROR = 3 } Status;

typedef struct Instance Instance;
typedef void (*LogFn)(Instance *inst, Status status, const char *category, const char *message);

/* Everything get/set FMU state must capture: copied as one block. */
typedef struct {
    double values[N_VARS];
    ModelState model;
    int64_t sample;      /* samples done since start time */
    double start_time;
    double time;         /* the host's communication time (the controller keeps its own clock: sample) */
    int dirty;           /* a parameter changed: model_prepare() before the next sample */
    InstanceState state;
} Snapshot;

struct Instance {
    char instance_name[128];
    LogFn log;
    void *env;           /* the FMI version's callbacks */
    int logging_on;
    Snapshot s;
    char resources[4096];              /* the FMU's resources folder, ending in '/'; "" if not given */
    void *data;                        /* a model's constant data (e.g. a table), not part of FMU state */
    void (*data_free)(void *data);     /* called by instance_free when set */
    char message[1024];                /* room for a model's formatted error message */
    char *strings[N_VARS];             /* String parameters' values (NULL: the start value); not FMU state */
};

Instance *instance_new(const char *name, LogFn log, void *env, int logging_on);
void instance_free(Instance *inst);
/* Store the resource location: a file:// URI (FMI 2) or a plain path (FMI 3). */
void instance_set_resources(Instance *inst, const char *location);
/* fopen(resources/NAME); on failure NULL and inst->message says "cannot open WHAT PATH (HINT)".
 * PATH (size bytes) receives the full path either way. */
FILE *resource_open(Instance *inst, const char *name, const char *mode, const char *what, const char *hint,
                    char *path, size_t size);
/* The state after instantiation: the compiled start values, then those of resources/START_VALUES_FILE. */
Status instance_reset(Instance *inst);
/* resources/START_VALUES_FILE, when there is one: the start values of the modelDescription.xml an export edited
 * ("NAME<tab>VALUE" lines, written by reflearn.fmi.build.repack), applied as if the host had set them, so that a
 * host that sets nothing runs what the XML says. RS_ERROR (logged, naming the file and line) on a bad line. */
Status instance_apply_start_values(Instance *inst);
#define START_VALUES_FILE "start_values.txt"
void logf_(Instance *inst, Status st, const char *fmt, ...);

/* 0 when the call is allowed in the current state, else logs and sets ST_ERROR */
int allowed(Instance *inst, const char *function, int states);

Status get_value(Instance *inst, unsigned vr, VarType type, double *value);
Status set_value(Instance *inst, unsigned vr, VarType type, double value);
/* String parameters: get gives the stored text (valid until the next set); set copies it. */
Status get_string(Instance *inst, unsigned vr, const char **value);
Status set_string(Instance *inst, unsigned vr, const char *value);
const char *string_value(const Instance *inst, unsigned vr);
#define STR(inst, name) string_value((inst), VR_##name)

Status enter_initialization(Instance *inst, double start_time);
Status exit_initialization(Instance *inst);
/* Any h > 0: runs every sample whose time falls in (t, t+h]; the outputs are those of the last one. */
Status do_step(Instance *inst, double t, double h);
Status terminate(Instance *inst);
double current_time(const Instance *inst);        /* the sample clock: start + samples done * Ts */
double communication_time(const Instance *inst);  /* where the host's last doStep ended */

/* FMU state snapshots, shared by both APIs; NULL / RS_ERROR with a log message on failure.
 * A snapshot is the Snapshot block followed by the model's extra state (MODEL_HOOKS). */
void *state_get(Instance *inst, void *reuse);
Status state_set(Instance *inst, const void *state);
void state_free(void *state);
size_t state_size(const void *state);
Status state_serialize(Instance *inst, const void *state, unsigned char *bytes, size_t size);
void *state_deserialize(Instance *inst, const unsigned char *bytes, size_t size);

/* Implemented by each model (model.c). Return 0 on success, else a message. */
void model_start(Instance *inst);                 /* state after instantiation / reset */
const char *model_prepare(Instance *inst);        /* derived quantities from parameters */
const char *model_initialize(Instance *inst);     /* outputs at the start time */
const char *model_sample(Instance *inst);         /* advance exactly one sample time */
double model_sample_time(const Instance *inst);

/* Optional hooks: a model whose config.h defines MODEL_HOOKS implements these too.
 * Its state beyond ModelState (arrays sized by a parameter, in Instance.data) is saved
 * and restored with the FMU state as `model_extra_size` bytes after the Snapshot. */
#ifdef MODEL_HOOKS
size_t model_extra_size(const Instance *inst);                 /* bytes of extra state now */
void model_extra_save(const Instance *inst, unsigned char *dst);
/* restore from `size` bytes (after the Snapshot is restored); a message on failure */
const char *model_extra_load(Instance *inst, const unsigned char *src, size_t size);
const char *model_terminate(Instance *inst);                   /* at fmiTerminate; a message on failure */
void model_input_set(Instance *inst, unsigned vr);             /* after an input was set */
#endif

#define V(inst, name) ((inst)->s.values[VR_##name])

#if defined(__GNUC__) && !defined(_WIN32)
#pragma GCC visibility pop
#endif

#endif
