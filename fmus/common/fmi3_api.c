/* FMI 3.0 co-simulation API on top of instance.c. */
#include <stdlib.h>
#include <string.h>
#include "fmi3Functions.h"
#include "instance.h"

typedef struct { fmi3InstanceEnvironment env; fmi3LogMessageCallback log; } Callbacks3;

#define INST ((Instance *)instance)
#define GUARD(fn, states) do { if (!instance) return fmi3Error; if (allowed(INST, fn, states)) return fmi3Error; } while (0)
#define READABLE (ST_INITIALIZATION | ST_STEP | ST_TERMINATED | ST_ERROR)
#define WRITABLE (ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP)

static void log_fmi3(Instance *inst, Status st, const char *category, const char *message) {
    Callbacks3 *cb = (Callbacks3 *)inst->env;
    if (cb && cb->log) cb->log(cb->env, (fmi3Status)st, category, message);
}

static fmi3Status unsupported(fmi3Instance instance, const char *fn) {
    if (instance) logf_(INST, RS_ERROR, "%s is not supported by %s", fn, MODEL_IDENTIFIER_STRING);
    return fmi3Error;
}

static fmi3Status no_variables(fmi3Instance instance, const char *fn, size_t n) {
    if (!instance) return fmi3Error;
    if (n == 0) return fmi3OK;
    logf_(INST, RS_ERROR, "%s: this model has no variables of that type", fn);
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t n, const fmi3String cats[]) {
    (void)n; (void)cats;
    GUARD("fmi3SetDebugLogging", ST_ANY);
    INST->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String name, fmi3String token, fmi3String resourcePath,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
        const fmi3ValueReference required[], size_t nRequired, fmi3InstanceEnvironment env,
        fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible; (void)earlyReturnAllowed; (void)required; (void)nRequired; (void)intermediateUpdate;
    Callbacks3 *cb = (Callbacks3 *)malloc(sizeof *cb);
    if (!cb) return NULL;
    cb->env = env;
    cb->log = logMessage;
    Instance *inst = instance_new(name, log_fmi3, cb, loggingOn);
    if (!inst) { free(cb); return NULL; }
    instance_set_resources(inst, resourcePath);
    if (eventModeUsed) {
        logf_(inst, RS_ERROR, "%s has no events: instantiate it with eventModeUsed = false", MODEL_IDENTIFIER_STRING);
    } else if (!token || strcmp(token, MODEL_GUID) != 0) {
        logf_(inst, RS_ERROR, "instantiation token %s does not match this binary's %s", token ? token : "(null)", MODEL_GUID);
    } else if (instance_apply_start_values(inst) == RS_OK) {
        return inst;
    }
    free(cb);
    instance_free(inst);
    return NULL;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String name, fmi3String token, fmi3String resourcePath,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage) {
    (void)name; (void)token; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage) logMessage(env, fmi3Error, "logStatusError", MODEL_IDENTIFIER_STRING " supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String name, fmi3String token, fmi3String resourcePath,
        fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment env, fmi3LogMessageCallback logMessage,
        fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lock, fmi3UnlockPreemptionCallback unlock) {
    (void)clockUpdate; (void)lock; (void)unlock;
    return fmi3InstantiateModelExchange(name, token, resourcePath, visible, loggingOn, env, logMessage);
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (!instance) return;
    free(INST->env);
    instance_free(INST);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean tolDefined, fmi3Float64 tol,
                                       fmi3Float64 startTime, fmi3Boolean stopDefined, fmi3Float64 stopTime) {
    (void)tolDefined; (void)tol; (void)stopDefined; (void)stopTime;
    GUARD("fmi3EnterInitializationMode", ST_INSTANTIATED);
    return (fmi3Status)enter_initialization(INST, startTime);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    GUARD("fmi3ExitInitializationMode", ST_INITIALIZATION);
    return (fmi3Status)exit_initialization(INST);
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    GUARD("fmi3Terminate", ST_STEP);
    return (fmi3Status)terminate(INST);
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    GUARD("fmi3Reset", ST_ANY);
    return (fmi3Status)instance_reset(INST);
}

#define GETSET(NAME, CTYPE, VTYPE)                                                            \
fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, CTYPE v[], size_t nv) { \
    GUARD("fmi3Get" #NAME, READABLE);                                                         \
    if (nv != n) { logf_(INST, RS_ERROR, "fmi3Get" #NAME ": only scalar variables (nValues = nValueReferences)"); return fmi3Error; } \
    for (size_t i = 0; i < n; i++) {                                                          \
        double x;                                                                             \
        if (get_value(INST, vr[i], VTYPE, &x) != RS_OK) return fmi3Error;                     \
        v[i] = (CTYPE)x;                                                                      \
    }                                                                                         \
    return fmi3OK;                                                                            \
}                                                                                             \
fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const CTYPE v[], size_t nv) { \
    GUARD("fmi3Set" #NAME, WRITABLE);                                                         \
    if (nv != n) { logf_(INST, RS_ERROR, "fmi3Set" #NAME ": only scalar variables (nValues = nValueReferences)"); return fmi3Error; } \
    for (size_t i = 0; i < n; i++)                                                            \
        if (set_value(INST, vr[i], VTYPE, (double)v[i]) != RS_OK) return fmi3Error;           \
    return fmi3OK;                                                                            \
}

GETSET(Float64, fmi3Float64, TYPE_REAL)
GETSET(Int32, fmi3Int32, TYPE_INT)

#define NOVARS(NAME, CTYPE)                                                                   \
fmi3Status fmi3Get##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, CTYPE v[], size_t nv) { \
    (void)vr; (void)v; (void)nv; return no_variables(instance, "fmi3Get" #NAME, n); }          \
fmi3Status fmi3Set##NAME(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const CTYPE v[], size_t nv) { \
    (void)vr; (void)v; (void)nv; return no_variables(instance, "fmi3Set" #NAME, n); }

NOVARS(Float32, fmi3Float32)
NOVARS(Int8, fmi3Int8)
NOVARS(UInt8, fmi3UInt8)
NOVARS(Int16, fmi3Int16)
NOVARS(UInt16, fmi3UInt16)
NOVARS(UInt32, fmi3UInt32)
NOVARS(Int64, fmi3Int64)
NOVARS(UInt64, fmi3UInt64)
NOVARS(Boolean, fmi3Boolean)

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3String v[], size_t nv) {
    GUARD("fmi3GetString", READABLE);
    if (nv != n) { logf_(INST, RS_ERROR, "fmi3GetString: only scalar variables (nValues = nValueReferences)"); return fmi3Error; }
    for (size_t i = 0; i < n; i++)
        if (get_string(INST, vr[i], &v[i]) != RS_OK) return fmi3Error;
    return fmi3OK;
}
fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3String v[], size_t nv) {
    GUARD("fmi3SetString", WRITABLE);
    if (nv != n) { logf_(INST, RS_ERROR, "fmi3SetString: only scalar variables (nValues = nValueReferences)"); return fmi3Error; }
    for (size_t i = 0; i < n; i++)
        if (set_string(INST, vr[i], v[i]) != RS_OK) return fmi3Error;
    return fmi3OK;
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, size_t sizes[], fmi3Binary v[], size_t nv) {
    (void)vr; (void)sizes; (void)v; (void)nv; return no_variables(instance, "fmi3GetBinary", n);
}
fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const size_t sizes[], const fmi3Binary v[], size_t nv) {
    (void)vr; (void)sizes; (void)v; (void)nv; return no_variables(instance, "fmi3SetBinary", n);
}
fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Clock v[]) {
    (void)vr; (void)v; return no_variables(instance, "fmi3GetClock", n);
}
fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Clock v[]) {
    (void)vr; (void)v; return no_variables(instance, "fmi3SetClock", n);
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *state) {
    GUARD("fmi3GetFMUState", ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP | ST_TERMINATED);
    *state = state_get(INST, *state);
    return *state ? fmi3OK : fmi3Error;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState state) {
    GUARD("fmi3SetFMUState", ST_INSTANTIATED | ST_INITIALIZATION | ST_STEP | ST_TERMINATED);
    return (fmi3Status)state_set(INST, state);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *state) {
    if (!instance) return fmi3Error;
    if (state) { state_free(*state); *state = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState state, size_t *size) {
    if (!instance) return fmi3Error;
    *size = state_size(state);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[], size_t size) {
    if (!instance) return fmi3Error;
    return (fmi3Status)state_serialize(INST, state, (unsigned char *)bytes, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte bytes[], size_t size, fmi3FMUState *state) {
    if (!instance) return fmi3Error;
    *state = state_deserialize(INST, (const unsigned char *)bytes, size);
    return *state ? fmi3OK : fmi3Error;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    GUARD("fmi3EnterStepMode", ST_STEP);  /* already in step mode: event mode is never used */
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetPrior,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    (void)noSetPrior;
    GUARD("fmi3DoStep", ST_STEP);
    fmi3Status st = (fmi3Status)do_step(INST, t, h);
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = communication_time(INST);
    return st;
}

/* Everything below belongs to model exchange, scheduled execution, clocks or
 * derivatives, none of which this FMU declares. */
#define UNSUPPORTED0(NAME) fmi3Status NAME(fmi3Instance instance) { return unsupported(instance, #NAME); }
UNSUPPORTED0(fmi3EnterEventMode)
UNSUPPORTED0(fmi3EnterConfigurationMode)
UNSUPPORTED0(fmi3ExitConfigurationMode)
UNSUPPORTED0(fmi3EvaluateDiscreteStates)
UNSUPPORTED0(fmi3EnterContinuousTimeMode)

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference vr, size_t *n) {
    (void)vr; (void)n; return unsupported(instance, "fmi3GetNumberOfVariableDependencies"); }
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference d, size_t ed[], fmi3ValueReference ind[],
        size_t ei[], fmi3DependencyKind k[], size_t n) {
    (void)d; (void)ed; (void)ind; (void)ei; (void)k; (void)n; return unsupported(instance, "fmi3GetVariableDependencies"); }
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
        size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[], size_t nr) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)r; (void)nr; return unsupported(instance, "fmi3GetDirectionalDerivative"); }
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[],
        size_t nk, const fmi3Float64 s[], size_t ns, fmi3Float64 r[], size_t nr) {
    (void)u; (void)nu; (void)k; (void)nk; (void)s; (void)ns; (void)r; (void)nr; return unsupported(instance, "fmi3GetAdjointDerivative"); }
fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 iv[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)iv; (void)q; return unsupported(instance, "fmi3GetIntervalDecimal"); }
fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[], fmi3IntervalQualifier q[]) {
    (void)vr; (void)n; (void)c; (void)r; (void)q; return unsupported(instance, "fmi3GetIntervalFraction"); }
fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; return unsupported(instance, "fmi3GetShiftDecimal"); }
fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, fmi3UInt64 c[], fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; return unsupported(instance, "fmi3GetShiftFraction"); }
fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 iv[]) {
    (void)vr; (void)n; (void)iv; return unsupported(instance, "fmi3SetIntervalDecimal"); }
fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; return unsupported(instance, "fmi3SetIntervalFraction"); }
fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Float64 s[]) {
    (void)vr; (void)n; (void)s; return unsupported(instance, "fmi3SetShiftDecimal"); }
fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3UInt64 c[], const fmi3UInt64 r[]) {
    (void)vr; (void)n; (void)c; (void)r; return unsupported(instance, "fmi3SetShiftFraction"); }
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *a, fmi3Boolean *b, fmi3Boolean *c, fmi3Boolean *d,
        fmi3Boolean *e, fmi3Float64 *f) {
    (void)a; (void)b; (void)c; (void)d; (void)e; (void)f; return unsupported(instance, "fmi3UpdateDiscreteStates"); }
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean a, fmi3Boolean *b, fmi3Boolean *c) {
    (void)a; (void)b; (void)c; return unsupported(instance, "fmi3CompletedIntegratorStep"); }
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 t) { (void)t; return unsupported(instance, "fmi3SetTime"); }
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 x[], size_t n) {
    (void)x; (void)n; return unsupported(instance, "fmi3SetContinuousStates"); }
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; return unsupported(instance, "fmi3GetContinuousStateDerivatives"); }
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; return unsupported(instance, "fmi3GetEventIndicators"); }
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; return unsupported(instance, "fmi3GetContinuousStates"); }
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 x[], size_t n) {
    (void)x; (void)n; return unsupported(instance, "fmi3GetNominalsOfContinuousStates"); }
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *n) { (void)n; return unsupported(instance, "fmi3GetNumberOfEventIndicators"); }
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *n) { (void)n; return unsupported(instance, "fmi3GetNumberOfContinuousStates"); }
fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t n, const fmi3Int32 o[],
        fmi3Float64 v[], size_t nv) {
    (void)vr; (void)n; (void)o; (void)v; (void)nv; return unsupported(instance, "fmi3GetOutputDerivatives"); }
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference c, fmi3Float64 t) {
    (void)c; (void)t; return unsupported(instance, "fmi3ActivateModelPartition"); }
