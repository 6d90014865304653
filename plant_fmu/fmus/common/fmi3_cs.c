/*
 * The FMI 3.0 co-simulation layer for this repo's models: the same model interface (model_api.h) as the
 * FMI 2.0 layer, so a model built with either steps bit for bit alike. It owns the instance life cycle,
 * Float64 access, FMU state and logging.
 *
 * Every FMI 3.0 function is exported (an importer such as fmpy loads them all). Those this layer does not
 * support (Model Exchange, Scheduled Execution, event mode, clocks, configuration mode, derivatives,
 * variables of other types than Float64) log why and return fmi3Error.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "model_api.h"

typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEPPING, PHASE_TERMINATED } Phase;

typedef struct {
    ModelData data;
    Phase phase;
} Snapshot;

typedef struct {
    ModelData data;
    Phase phase;
    fmi3Boolean logging_on;
    fmi3LogMessageCallback logger;
    fmi3InstanceEnvironment env;
} Instance;

static void log_message(Instance *c, fmi3Status status, const char *category, const char *fmt, ...) {
    if (c == NULL || c->logger == NULL) return;
    if (status == fmi3OK && !c->logging_on) return;
    char buffer[512];
    va_list args;
    va_start(args, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, args);
    va_end(args);
    c->logger(c->env, status, category, buffer);
}

static fmi3Status fail(fmi3Instance c, const char *function, const char *why) {
    log_message((Instance *)c, fmi3Error, "logStatusError", "%s: %s", function, why);
    return fmi3Error;
}

/* the independent variable FMI 3.0 asks for: value reference N_REALS (modelDescription_fmi3.xml) */
#define VR_TIME N_REALS

#define UNSUPPORTED(function) fail(instance, function, "not supported by " MODEL_NAME)

/* ---- inquiry and instance life cycle ---- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    if (instance == NULL) return fmi3Error;
    ((Instance *)instance)->logging_on = loggingOn;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                               "fmi3InstantiateModelExchange: " MODEL_NAME " supports co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)instanceName; (void)resourcePath; (void)visible; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (eventModeUsed) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                                   "fmi3InstantiateCoSimulation: " MODEL_NAME " has no event mode");
        return NULL;
    }
    if (instantiationToken == NULL || strcmp(instantiationToken, MODEL_GUID) != 0) {
        if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                                   "fmi3InstantiateCoSimulation: instantiation token does not match " MODEL_GUID);
        return NULL;
    }
    Instance *c = calloc(1, sizeof(Instance));
    if (c == NULL) return NULL;
    c->logger = logMessage;
    c->env = instanceEnvironment;
    c->logging_on = loggingOn;
    model_set_start_values(&c->data);
    c->phase = PHASE_INSTANTIATED;
    return c;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage) logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                               "fmi3InstantiateScheduledExecution: " MODEL_NAME " supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (inst->phase != PHASE_INSTANTIATED)
        return fail(inst, "fmi3EnterInitializationMode", "only allowed after instantiation or reset");
    if (!isfinite(startTime)) return fail(inst, "fmi3EnterInitializationMode", "start time is not finite");
    inst->data.time = startTime;
    inst->phase = PHASE_INITIALIZATION;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (inst->phase != PHASE_INITIALIZATION) return fail(inst, "fmi3ExitInitializationMode", "not in initialization mode");
    const char *problem = model_initialize(&inst->data);
    if (problem != NULL) return fail(inst, "fmi3ExitInitializationMode", problem);
    model_outputs(&inst->data);
    inst->phase = PHASE_STEPPING;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return UNSUPPORTED("fmi3EnterEventMode"); }

fmi3Status fmi3Terminate(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    inst->phase = PHASE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    memset(&inst->data, 0, sizeof inst->data);
    model_set_start_values(&inst->data);
    inst->phase = PHASE_INSTANTIATED;
    return fmi3OK;
}

/* ---- variable access: Float64 only ---- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (nValues != nValueReferences) return fail(inst, "fmi3GetFloat64", "every variable is a scalar");
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] > VR_TIME) return fail(inst, "fmi3GetFloat64", "unknown value reference");
        values[i] = valueReferences[i] == VR_TIME ? inst->data.time : inst->data.r[valueReferences[i]];
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (nValues != nValueReferences) return fail(inst, "fmi3SetFloat64", "every variable is a scalar");
    for (size_t i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] >= N_REALS) return fail(inst, "fmi3SetFloat64", "unknown value reference");
        VariableKind kind = model_kinds[valueReferences[i]];
        if (kind == KIND_OUTPUT) return fail(inst, "fmi3SetFloat64", "an output cannot be set");
        if (kind == KIND_PARAMETER && inst->phase != PHASE_INSTANTIATED && inst->phase != PHASE_INITIALIZATION)
            return fail(inst, "fmi3SetFloat64", "a fixed parameter can only be set before initialization ends");
        if (!isfinite(values[i])) return fail(inst, "fmi3SetFloat64", "value is not finite");
    }
    for (size_t i = 0; i < nValueReferences; i++) inst->data.r[valueReferences[i]] = values[i];
    return fmi3OK;
}

/* the other types: no variable has them, so only an empty request succeeds */
#define NO_VARIABLES_OF(Type, ValueType, Const)                                                             \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[],            \
                             size_t nValueReferences, ValueType values[], size_t nValues) {                \
        (void)valueReferences; (void)values; (void)nValues;                                                \
        return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3Get" #Type, MODEL_NAME " has no " #Type " variables"); \
    }                                                                                                       \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference valueReferences[],            \
                             size_t nValueReferences, Const ValueType values[], size_t nValues) {          \
        (void)valueReferences; (void)values; (void)nValues;                                                \
        return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3Set" #Type, MODEL_NAME " has no " #Type " variables"); \
    }

NO_VARIABLES_OF(Float32, fmi3Float32, const)
NO_VARIABLES_OF(Int8, fmi3Int8, const)
NO_VARIABLES_OF(UInt8, fmi3UInt8, const)
NO_VARIABLES_OF(Int16, fmi3Int16, const)
NO_VARIABLES_OF(UInt16, fmi3UInt16, const)
NO_VARIABLES_OF(Int32, fmi3Int32, const)
NO_VARIABLES_OF(UInt32, fmi3UInt32, const)
NO_VARIABLES_OF(Int64, fmi3Int64, const)
NO_VARIABLES_OF(UInt64, fmi3UInt64, const)
NO_VARIABLES_OF(Boolean, fmi3Boolean, const)
NO_VARIABLES_OF(String, fmi3String, const)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3GetBinary", MODEL_NAME " has no Binary variables");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3SetBinary", MODEL_NAME " has no Binary variables");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    (void)valueReferences; (void)values;
    return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3GetClock", MODEL_NAME " has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    (void)valueReferences; (void)values;
    return nValueReferences == 0 ? fmi3OK : fail(instance, "fmi3SetClock", MODEL_NAME " has no clocks");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    return UNSUPPORTED("fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    return UNSUPPORTED("fmi3GetVariableDependencies");
}

/* ---- FMU state: a byte copy of the instance's data ---- */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL || FMUState == NULL) return fmi3Error;
    Snapshot *s = *FMUState ? (Snapshot *)*FMUState : malloc(sizeof(Snapshot));
    if (s == NULL) return fail(inst, "fmi3GetFMUState", "out of memory");
    s->data = inst->data;
    s->phase = inst->phase;
    *FMUState = s;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (FMUState == NULL) return fail(inst, "fmi3SetFMUState", "state is NULL");
    const Snapshot *s = (const Snapshot *)FMUState;
    inst->data = s->data;
    inst->phase = s->phase;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)instance;
    if (FMUState != NULL) {
        free(*FMUState);
        *FMUState = NULL;
    }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)instance; (void)FMUState;
    *size = sizeof(Snapshot);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size) {
    if (FMUState == NULL) return fail(instance, "fmi3SerializeFMUState", "state is NULL");
    if (size < sizeof(Snapshot)) return fail(instance, "fmi3SerializeFMUState", "buffer too small");
    memcpy(serializedState, FMUState, sizeof(Snapshot));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState) {
    if (size != sizeof(Snapshot)) return fail(instance, "fmi3DeserializeFMUState", "size does not match this FMU");
    Snapshot *s = malloc(sizeof(Snapshot));
    if (s == NULL) return fail(instance, "fmi3DeserializeFMUState", "out of memory");
    memcpy(s, serializedState, sizeof(Snapshot));
    *FMUState = s;
    return fmi3OK;
}

/* ---- not supported: derivatives, configuration, clocks, events, Model Exchange ---- */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return UNSUPPORTED("fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    return UNSUPPORTED("fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return UNSUPPORTED("fmi3EnterConfigurationMode"); }

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return UNSUPPORTED("fmi3ExitConfigurationMode"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return UNSUPPORTED("fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return UNSUPPORTED("fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return UNSUPPORTED("fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED("fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return UNSUPPORTED("fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED("fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return UNSUPPORTED("fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return UNSUPPORTED("fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { return UNSUPPORTED("fmi3EvaluateDiscreteStates"); }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime) {
    (void)discreteStatesNeedUpdate; (void)terminateSimulation; (void)nominalsOfContinuousStatesChanged;
    (void)valuesOfContinuousStatesChanged; (void)nextEventTimeDefined; (void)nextEventTime;
    return UNSUPPORTED("fmi3UpdateDiscreteStates");
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { return UNSUPPORTED("fmi3EnterContinuousTimeMode"); }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return UNSUPPORTED("fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time;
    return UNSUPPORTED("fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return UNSUPPORTED("fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return UNSUPPORTED("fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return UNSUPPORTED("fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return UNSUPPORTED("fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return UNSUPPORTED("fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators;
    return UNSUPPORTED("fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates;
    return UNSUPPORTED("fmi3GetNumberOfContinuousStates");
}

/* ---- co-simulation ---- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return UNSUPPORTED("fmi3EnterStepMode"); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues) {
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return UNSUPPORTED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *inst = (Instance *)instance;
    if (inst == NULL) return fmi3Error;
    if (inst->phase != PHASE_STEPPING) return fail(inst, "fmi3DoStep", "the FMU is not initialized");
    if (!(communicationStepSize > 0.0) || !isfinite(communicationStepSize))
        return fail(inst, "fmi3DoStep", "the step size must be positive and finite");
    double expected = inst->data.time;
    double tolerance = 1e-9 * fmax(1.0, fabs(expected));
    if (!isfinite(currentCommunicationPoint) || fabs(currentCommunicationPoint - expected) > tolerance) {
        log_message(inst, fmi3Error, "logStatusError",
                    "fmi3DoStep: communication point %.17g is not the expected %.17g",
                    currentCommunicationPoint, expected);
        return fmi3Error;
    }
    model_do_step(&inst->data, communicationStepSize);
    inst->data.time = currentCommunicationPoint + communicationStepSize;
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = inst->data.time;
    return fmi3OK;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return UNSUPPORTED("fmi3ActivateModelPartition");
}
