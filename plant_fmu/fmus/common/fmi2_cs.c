/*
 * The FMI 2.0 co-simulation layer shared by this repo's FMUs. It owns the instance life cycle,
 * variable access, FMU state and logging; the physics lives in each model's model.c.
 *
 * Every FMI 2.0 function is exported. Those the FMUs do not support (directional derivatives, input
 * derivatives, asynchronous steps, non-Real variables; Model Exchange unless the model provides its
 * derivatives) log why and return fmi2Error, so an importer gets a clear message instead of a missing
 * symbol. A model whose model.h defines MODEL_HAS_DERIVATIVES is served as Model Exchange too: the
 * importer integrates ModelData.x through fmi2SetContinuousStates / fmi2GetDerivatives, and the
 * model has no events.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2_cs.h"

typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEPPING, PHASE_TERMINATED } Phase;

typedef struct {
    ModelData data;
    Phase phase;
} Snapshot;

typedef struct {
    ModelData data;
    Phase phase;
    fmi2Boolean logging_on;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    fmi2Type type;
    char name[128];
} Instance;

static void log_message(Instance *c, fmi2Status status, const char *category, const char *fmt, ...) {
    if (c == NULL || c->logger == NULL) return;
    if (status == fmi2OK && !c->logging_on) return;
    char buffer[512];
    va_list args;
    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    c->logger(c->env, c->name, status, category, "%s", buffer);
}

static fmi2Status fail(Instance *c, const char *function, const char *why) {
    log_message(c, fmi2Error, "logStatusError", "%s: %s", function, why);
    return fmi2Error;
}

static fmi2Status unsupported(fmi2Component c, const char *function) {
    return fail((Instance *)c, function, "not supported by " MODEL_NAME);
}

/* ---- inquiry and instance life cycle ---- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    if (c == NULL) return fmi2Error;
    ((Instance *)c)->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)fmuResourceLocation;
    (void)visible;
    fmi2CallbackLogger logger = functions ? functions->logger : NULL;
    fmi2ComponentEnvironment env = functions ? functions->componentEnvironment : NULL;
    const char *name = instanceName ? instanceName : "";
#ifdef MODEL_HAS_DERIVATIVES
    const int supported = fmuType == fmi2CoSimulation || fmuType == fmi2ModelExchange;
#else
    const int supported = fmuType == fmi2CoSimulation;
#endif
    if (!supported) {
        if (logger) logger(env, name, fmi2Error, "logStatusError",
                           "fmi2Instantiate: " MODEL_NAME " does not support this interface type");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        if (logger) logger(env, name, fmi2Error, "logStatusError",
                           "fmi2Instantiate: GUID %s does not match " MODEL_GUID,
                           fmuGUID ? fmuGUID : "(null)");
        return NULL;
    }
    Instance *c = calloc(1, sizeof(Instance));
    if (c == NULL) return NULL;
    c->logger = logger;
    c->env = env;
    c->logging_on = loggingOn;
    c->type = fmuType;
    snprintf(c->name, sizeof c->name, "%s", name);
    model_set_start_values(&c->data);
    c->phase = PHASE_INSTANTIATED;
    return c;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->phase != PHASE_INSTANTIATED) return fail(inst, "fmi2SetupExperiment", "only allowed after instantiation");
    if (!isfinite(startTime)) return fail(inst, "fmi2SetupExperiment", "start time is not finite");
    inst->data.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->phase != PHASE_INSTANTIATED)
        return fail(inst, "fmi2EnterInitializationMode", "only allowed after instantiation or reset");
    inst->phase = PHASE_INITIALIZATION;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->phase != PHASE_INITIALIZATION)
        return fail(inst, "fmi2ExitInitializationMode", "not in initialization mode");
    const char *problem = model_initialize(&inst->data);
    if (problem != NULL) return fail(inst, "fmi2ExitInitializationMode", problem);
    model_outputs(&inst->data);
    inst->phase = PHASE_STEPPING;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    inst->phase = PHASE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    memset(&inst->data, 0, sizeof inst->data);
    model_set_start_values(&inst->data);
    inst->phase = PHASE_INSTANTIATED;
    return fmi2OK;
}

/* ---- variable access ---- */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_REALS) return fail(inst, "fmi2GetReal", "unknown value reference");
        value[i] = inst->data.r[vr[i]];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_REALS) return fail(inst, "fmi2SetReal", "unknown value reference");
        VariableKind kind = model_kinds[vr[i]];
        if (kind == KIND_OUTPUT) return fail(inst, "fmi2SetReal", "an output cannot be set");
        if (kind == KIND_PARAMETER && inst->phase != PHASE_INSTANTIATED && inst->phase != PHASE_INITIALIZATION)
            return fail(inst, "fmi2SetReal", "a fixed parameter can only be set before initialization ends");
        if (!isfinite(value[i])) return fail(inst, "fmi2SetReal", "value is not finite");
    }
    for (size_t i = 0; i < nvr; i++) inst->data.r[vr[i]] = value[i];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2GetInteger", MODEL_NAME " has no Integer variables");
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2GetBoolean", MODEL_NAME " has no Boolean variables");
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2GetString", MODEL_NAME " has no String variables");
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2SetInteger", MODEL_NAME " has no Integer variables");
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2SetBoolean", MODEL_NAME " has no Boolean variables");
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr; (void)value;
    return nvr == 0 ? fmi2OK : fail((Instance *)c, "fmi2SetString", MODEL_NAME " has no String variables");
}

/* ---- FMU state: a byte copy of the instance's data ---- */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    Instance *inst = (Instance *)c;
    if (inst == NULL || state == NULL) return fmi2Error;
    Snapshot *s = *state ? (Snapshot *)*state : malloc(sizeof(Snapshot));
    if (s == NULL) return fail(inst, "fmi2GetFMUstate", "out of memory");
    s->data = inst->data;
    s->phase = inst->phase;
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (state == NULL) return fail(inst, "fmi2SetFMUstate", "state is NULL");
    const Snapshot *s = (const Snapshot *)state;
    inst->data = s->data;
    inst->phase = s->phase;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    (void)c;
    if (state != NULL) {
        free(*state);
        *state = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)c;
    (void)state;
    *size = sizeof(Snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte serializedState[], size_t size) {
    Instance *inst = (Instance *)c;
    if (state == NULL) return fail(inst, "fmi2SerializeFMUstate", "state is NULL");
    if (size < sizeof(Snapshot)) return fail(inst, "fmi2SerializeFMUstate", "buffer too small");
    memcpy(serializedState, state, sizeof(Snapshot));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *state) {
    Instance *inst = (Instance *)c;
    if (size != sizeof(Snapshot)) return fail(inst, "fmi2DeSerializeFMUstate", "size does not match this FMU");
    Snapshot *s = malloc(sizeof(Snapshot));
    if (s == NULL) return fail(inst, "fmi2DeSerializeFMUstate", "out of memory");
    memcpy(s, serializedState, sizeof(Snapshot));
    *state = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return unsupported(c, "fmi2GetDirectionalDerivative");
}

/* ---- model exchange: served when the model provides its derivatives ---- */

#ifdef MODEL_HAS_DERIVATIVES

static Instance *continuous(fmi2Component c, const char *function) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return NULL;
    if (inst->type != fmi2ModelExchange) {
        fail(inst, function, "not supported by a co-simulation instance of " MODEL_NAME);
        return NULL;
    }
    if (inst->phase != PHASE_STEPPING) {
        fail(inst, function, "the FMU is not initialized");
        return NULL;
    }
    return inst;
}

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    return continuous(c, "fmi2EnterEventMode") ? fmi2OK : fmi2Error;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    if (!continuous(c, "fmi2NewDiscreteStates") || eventInfo == NULL) return fmi2Error;
    /* no discrete states, no events */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    return continuous(c, "fmi2EnterContinuousTimeMode") ? fmi2OK : fmi2Error;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!continuous(c, "fmi2CompletedIntegratorStep") || enterEventMode == NULL || terminateSimulation == NULL)
        return fmi2Error;
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->type != fmi2ModelExchange)
        return fail(inst, "fmi2SetTime", "not supported by a co-simulation instance of " MODEL_NAME);
    if (!isfinite(time)) return fail(inst, "fmi2SetTime", "time is not finite");
    inst->data.time = time;
    return fmi2OK;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    Instance *inst = continuous(c, "fmi2SetContinuousStates");
    if (inst == NULL) return fmi2Error;
    if (nx != N_STATES) return fail(inst, "fmi2SetContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++)
        if (!isfinite(x[i])) return fail(inst, "fmi2SetContinuousStates", "a state is not finite");
    for (size_t i = 0; i < nx; i++) inst->data.x[i] = x[i];
    model_outputs(&inst->data);
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    Instance *inst = continuous(c, "fmi2GetDerivatives");
    if (inst == NULL) return fmi2Error;
    if (nx != N_STATES) return fail(inst, "fmi2GetDerivatives", "wrong number of states");
    model_derivatives(&inst->data, derivatives);
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators;
    return ni == 0 ? fmi2OK : fail((Instance *)c, "fmi2GetEventIndicators", MODEL_NAME " has no event indicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    Instance *inst = continuous(c, "fmi2GetContinuousStates");
    if (inst == NULL) return fmi2Error;
    if (nx != N_STATES) return fail(inst, "fmi2GetContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) x[i] = inst->data.x[i];
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (nx != N_STATES) return fail(inst, "fmi2GetNominalsOfContinuousStates", "wrong number of states");
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}

#else

fmi2Status fmi2EnterEventMode(fmi2Component c) { return unsupported(c, "fmi2EnterEventMode"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    (void)eventInfo;
    return unsupported(c, "fmi2NewDiscreteStates");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return unsupported(c, "fmi2EnterContinuousTimeMode"); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(c, "fmi2CompletedIntegratorStep");
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    (void)time;
    return unsupported(c, "fmi2SetTime");
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return unsupported(c, "fmi2SetContinuousStates");
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    (void)derivatives; (void)nx;
    return unsupported(c, "fmi2GetDerivatives");
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    (void)eventIndicators; (void)ni;
    return unsupported(c, "fmi2GetEventIndicators");
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    (void)x; (void)nx;
    return unsupported(c, "fmi2GetContinuousStates");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    (void)x_nominal; (void)nx;
    return unsupported(c, "fmi2GetNominalsOfContinuousStates");
}

#endif

/* ---- co-simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return unsupported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (inst->type != fmi2CoSimulation) return fail(inst, "fmi2DoStep", "only for a co-simulation instance");
    if (inst->phase != PHASE_STEPPING) return fail(inst, "fmi2DoStep", "the FMU is not initialized");
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize))
        return fail(inst, "fmi2DoStep", "the step size must be positive and finite");
    double expected = inst->data.time;
    double tolerance = 1e-9 * fmax(1.0, fabs(expected));
    if (!isfinite(currentCommunicationPoint) || fabs(currentCommunicationPoint - expected) > tolerance) {
        log_message(inst, fmi2Error, "logStatusError",
                    "fmi2DoStep: communication point %.17g is not the expected %.17g",
                    currentCommunicationPoint, expected);
        return fmi2Error;
    }
    model_do_step(&inst->data, communicationStepSize);
    inst->data.time = currentCommunicationPoint + communicationStepSize;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { return unsupported(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Instance *inst = (Instance *)c;
    if (inst == NULL) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return unsupported(c, "fmi2GetRealStatus for this status kind");
    *value = inst->data.time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s; (void)value;
    return unsupported(c, "fmi2GetStringStatus");
}
