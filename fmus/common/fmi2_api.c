/* FMI 2.0 co-simulation API on top of instance.c. */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "fmi2Functions.h"
#include "instance.h"

#define INST ((Instance *)c)
#define GUARD(fn, states) do { if (!c) return fmi2Error; if (allowed(INST, fn, states)) return fmi2Error; } while (0)

static void log_fmi2(Instance *inst, Status st, const char *category, const char *message) {
    const fmi2CallbackFunctions *cb = (const fmi2CallbackFunctions *)inst->env;
    if (cb && cb->logger)
        cb->logger(cb->componentEnvironment, inst->instance_name, (fmi2Status)st, category, "%s", message);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String cats[]) {
    (void)n; (void)cats;
    GUARD("fmi2SetDebugLogging", ST_ANY);
    INST->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)visible;
    static fmi2CallbackFunctions none = {0};
    fmi2CallbackFunctions *cb = (fmi2CallbackFunctions *)malloc(sizeof *cb);
    if (!cb) return NULL;
    *cb = functions ? *functions : none;
    Instance *inst = instance_new(name, log_fmi2, cb, loggingOn);
    if (!inst) { free(cb); return NULL; }
    instance_set_resources(inst, resources);
    if (type != fmi2CoSimulation) {
        logf_(inst, RS_ERROR, "%s supports co-simulation only", MODEL_IDENTIFIER_STRING);
    } else if (!guid || strcmp(guid, MODEL_GUID) != 0) {
        logf_(inst, RS_ERROR, "GUID %s does not match this binary's %s", guid ? guid : "(null)", MODEL_GUID);
    } else if (instance_apply_start_values(inst) == RS_OK) {
        return inst;
    }
    free(cb);
    instance_free(inst);
    return NULL;
}

void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(INST->env);
    instance_free(INST);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stop;
    GUARD("fmi2SetupExperiment", ST_INSTANTIATED);
    INST->s.start_time = start;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    GUARD("fmi2EnterInitializationMode", ST_INSTANTIATED);
    return (fmi2Status)enter_initialization(INST, INST->s.start_time);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    GUARD("fmi2ExitInitializationMode", ST_INITIALIZATION);
    return (fmi2Status)exit_initialization(INST);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    GUARD("fmi2Terminate", ST_STEP);
    return (fmi2Status)terminate(INST);
}

fmi2Status fmi2Reset(fmi2Component c) {
    GUARD("fmi2Reset", ST_ANY);
    return (fmi2Status)instance_reset(INST);
}

#define GETSET(NAME, CTYPE, VTYPE, FROM, TO)                                                  \
fmi2Status fmi2Get##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, CTYPE v[]) { \
    GUARD("fmi2Get" #NAME, ST_INITIALIZATION | ST_STEP | ST_TERMINATED | ST_ERROR);          \
    for (size_t i = 0; i < n; i++) {                                                          \
        double x;                                                                             \
        if (get_value(INST, vr[i], VTYPE, &x) != RS_OK) return fmi2Error;                     \
        v[i] = FROM;                                                                          \
    }                                                                                         \
    return fmi2OK;                                                                            \
}                                                                                             \
fmi2Status fmi2Set##NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n, const CTYPE v[]) { \
    GUARD("fmi2Set" #NAME, ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP);                    \
    for (size_t i = 0; i < n; i++)                                                            \
        if (set_value(INST, vr[i], VTYPE, TO) != RS_OK) return fmi2Error;                     \
    return fmi2OK;                                                                            \
}

GETSET(Real, fmi2Real, TYPE_REAL, x, v[i])
GETSET(Integer, fmi2Integer, TYPE_INT, (fmi2Integer)x, (double)v[i])

static fmi2Status no_variables(fmi2Component c, const char *fn, size_t n) {
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    logf_(INST, RS_ERROR, "%s: this model has no variables of that type", fn);
    return fmi2Error;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) {
    (void)vr; (void)v; return no_variables(c, "fmi2GetBoolean", n);
}
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) {
    (void)vr; (void)v; return no_variables(c, "fmi2SetBoolean", n);
}
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) {
    GUARD("fmi2GetString", ST_INITIALIZATION | ST_STEP | ST_TERMINATED | ST_ERROR);
    for (size_t i = 0; i < n; i++)
        if (get_string(INST, vr[i], &v[i]) != RS_OK) return fmi2Error;
    return fmi2OK;
}
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) {
    GUARD("fmi2SetString", ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP);
    for (size_t i = 0; i < n; i++)
        if (set_string(INST, vr[i], v[i]) != RS_OK) return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    GUARD("fmi2GetFMUstate", ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP | ST_TERMINATED);
    *state = state_get(INST, *state);
    return *state ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    GUARD("fmi2SetFMUstate", ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP | ST_TERMINATED);
    return (fmi2Status)state_set(INST, state);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    if (!c) return fmi2Error;
    if (state) { state_free(*state); *state = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    if (!c) return fmi2Error;
    *size = state_size(state);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[], size_t size) {
    if (!c) return fmi2Error;
    return (fmi2Status)state_serialize(INST, state, (unsigned char *)bytes, size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *state) {
    if (!c) return fmi2Error;
    *state = state_deserialize(INST, (const unsigned char *)bytes, size);
    return *state ? fmi2OK : fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)dv; (void)dz;
    if (!c) return fmi2Error;
    logf_(INST, RS_ERROR, "fmi2GetDirectionalDerivative is not supported");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    logf_(INST, RS_ERROR, "fmi2SetRealInputDerivatives is not supported (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)order; (void)value;
    if (!c) return fmi2Error;
    if (n == 0) return fmi2OK;
    logf_(INST, RS_ERROR, "fmi2GetRealOutputDerivatives is not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    GUARD("fmi2DoStep", ST_STEP);
    return (fmi2Status)do_step(INST, t, h);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    GUARD("fmi2CancelStep", ST_STEP);
    logf_(INST, RS_ERROR, "fmi2CancelStep: doStep never runs asynchronously here");
    return fmi2Error;
}

static fmi2Status no_status(fmi2Component c, const char *fn) {
    if (!c) return fmi2Error;
    logf_(INST, RS_ERROR, "%s: doStep never returns fmi2Pending", fn);
    return fmi2Discard;
}
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v) { (void)s; (void)v; return no_status(c, "fmi2GetStatus"); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v) {
    if (c && s == fmi2LastSuccessfulTime) { *v = communication_time(INST); return fmi2OK; }
    return no_status(c, "fmi2GetRealStatus");
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v) { (void)s; (void)v; return no_status(c, "fmi2GetIntegerStatus"); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v) {
    if (c && s == fmi2Terminated) { *v = fmi2False; return fmi2OK; }
    return no_status(c, "fmi2GetBooleanStatus");
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v) { (void)s; (void)v; return no_status(c, "fmi2GetStringStatus"); }
