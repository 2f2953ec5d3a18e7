/* FMI 3.0 entry points (Model Exchange and Co-Simulation) over the lapsim runtime.
 * Only type and status translation lives here; the behaviour is in lapsim_core.c. */
#include <stdlib.h>

#include "fmi3Functions.h"
#include "lapsim_core.h"

typedef struct {
    fmi3LogMessageCallback log_message;
    fmi3InstanceEnvironment environment;
} fmi3_host;

static void fmi3_log(void *environment, const char *instance_name, int status, const char *category, const char *message) {
    fmi3_host *host = (fmi3_host *)environment;
    (void)instance_name;
    if (host != NULL && host->log_message != NULL) {
        host->log_message(host->environment, (fmi3Status)status, category, message);
    }
}

#define INSTANCE ((lsm_instance *)instance)
#define STATUS(expression) ((fmi3Status)(expression))

static fmi3Instance fmi3_instantiate(fmi3String name, fmi3String token, fmi3Boolean logging_on, lsm_interface kind,
                                     fmi3InstanceEnvironment environment, fmi3LogMessageCallback log_message) {
    lsm_instance *inst;
    fmi3_host *host = (fmi3_host *)calloc(1, sizeof(fmi3_host));
    if (host == NULL) return NULL;
    host->log_message = log_message;
    host->environment = environment;
    inst = lsm_instantiate(name, token, kind, fmi3_log, host, logging_on);
    if (inst == NULL) free(host);
    return inst;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories, const fmi3String categories[]) {
    (void)nCategories;
    (void)categories;
    if (instance == NULL) return fmi3Error;
    lsm_set_logging(INSTANCE, loggingOn);
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                          fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage) {
    (void)resourcePath;
    (void)visible;
    return fmi3_instantiate(instanceName, instantiationToken, loggingOn, LSM_MODEL_EXCHANGE, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                         fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)resourcePath;
    (void)visible;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)intermediateUpdate;
    if (eventModeUsed || nRequiredIntermediateVariables > 0) {
        /* hasEventMode is false and there are no intermediate variables */
        if (logMessage != NULL) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "fmi3InstantiateCoSimulation: event mode and intermediate variables are not offered");
        }
        return NULL;
    }
    return fmi3_instantiate(instanceName, instantiationToken, loggingOn, LSM_CO_SIMULATION, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
                                               fmi3Boolean visible, fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment, fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate, fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "fmi3InstantiateScheduledExecution: not offered");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    if (instance == NULL) return;
    free(lsm_environment(INSTANCE));
    lsm_free(INSTANCE);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    (void)stopTimeDefined;
    (void)stopTime;
    if (instance == NULL) return fmi3Error;
    if (lsm_setup(INSTANCE, toleranceDefined ? tolerance : 0.0, startTime) != LSM_OK) return fmi3Error;
    return STATUS(lsm_enter_initialization(INSTANCE));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) { return STATUS(lsm_exit_initialization(INSTANCE)); }
fmi3Status fmi3EnterEventMode(fmi3Instance instance) { return STATUS(lsm_enter_event_mode(INSTANCE)); }
fmi3Status fmi3Terminate(fmi3Instance instance) { return STATUS(lsm_terminate(INSTANCE)); }
fmi3Status fmi3Reset(fmi3Instance instance) { return STATUS(lsm_reset(INSTANCE)); }

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    size_t i;
    if (instance == NULL) return fmi3Error;
    if (nValues != nValueReferences || (nValueReferences > 0 && (valueReferences == NULL || values == NULL))) {
        lsm_log_error(INSTANCE, "fmi3GetFloat64", "nValues must equal nValueReferences (all variables are scalars)");
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        if (lsm_get_float64(INSTANCE, "fmi3GetFloat64", valueReferences[i], &values[i]) != LSM_OK) return fmi3Error;
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues) {
    size_t i;
    if (instance == NULL) return fmi3Error;
    if (nValues != nValueReferences || (nValueReferences > 0 && (valueReferences == NULL || values == NULL))) {
        lsm_log_error(INSTANCE, "fmi3SetFloat64", "nValues must equal nValueReferences (all variables are scalars)");
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        if (lsm_set_float64(INSTANCE, "fmi3SetFloat64", valueReferences[i], values[i]) != LSM_OK) return fmi3Error;
    }
    return fmi3OK;
}

/* The model has Float64 variables only: any reference of another type is unknown. */
#define NO_VARIABLES(function, value_type)                                                                 \
    fmi3Status function(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences, \
                        value_type values[], size_t nValues) {                                            \
        (void)valueReferences;                                                                            \
        (void)values;                                                                                     \
        (void)nValues;                                                                                    \
        return STATUS(lsm_no_variables_of_type(INSTANCE, #function, nValueReferences));                  \
    }

NO_VARIABLES(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES(fmi3GetInt8, fmi3Int8)
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES(fmi3GetInt16, fmi3Int16)
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES(fmi3GetInt32, fmi3Int32)
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES(fmi3GetInt64, fmi3Int64)
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES(fmi3GetString, fmi3String)
NO_VARIABLES(fmi3SetFloat32, const fmi3Float32)
NO_VARIABLES(fmi3SetInt8, const fmi3Int8)
NO_VARIABLES(fmi3SetUInt8, const fmi3UInt8)
NO_VARIABLES(fmi3SetInt16, const fmi3Int16)
NO_VARIABLES(fmi3SetUInt16, const fmi3UInt16)
NO_VARIABLES(fmi3SetInt32, const fmi3Int32)
NO_VARIABLES(fmi3SetUInt32, const fmi3UInt32)
NO_VARIABLES(fmi3SetInt64, const fmi3Int64)
NO_VARIABLES(fmi3SetUInt64, const fmi3UInt64)
NO_VARIABLES(fmi3SetBoolean, const fmi3Boolean)
NO_VARIABLES(fmi3SetString, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetBinary", nValueReferences));
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    (void)valueReferences;
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetBinary", nValueReferences));
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[]) {
    (void)valueReferences;
    (void)values;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetClock", nValueReferences));
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[]) {
    (void)valueReferences;
    (void)values;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetClock", nValueReferences));
}

static fmi3Status fmi3_not_offered(fmi3Instance instance, const char *function) {
    if (instance == NULL) return fmi3Error;
    lsm_log_error(INSTANCE, function, "not offered by this FMU (see the capability flags)");
    return fmi3Error;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference, size_t *nDependencies) {
    (void)valueReference;
    (void)nDependencies;
    return fmi3_not_offered(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return fmi3_not_offered(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) { return STATUS(lsm_get_state(INSTANCE, FMUState)); }
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) { return STATUS(lsm_set_state(INSTANCE, FMUState)); }
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) { return STATUS(lsm_free_state(INSTANCE, FMUState)); }

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState;
    if (instance == NULL || size == NULL) return fmi3Error;
    *size = lsm_serialized_size();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[], size_t size) {
    return STATUS(lsm_serialize(INSTANCE, FMUState, serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size, fmi3FMUState *FMUState) {
    return STATUS(lsm_deserialize(INSTANCE, serializedState, size, FMUState));
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return fmi3_not_offered(instance, "fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity) {
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return fmi3_not_offered(instance, "fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return fmi3_not_offered(instance, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return fmi3_not_offered(instance, "fmi3ExitConfigurationMode"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)intervals;
    (void)qualifiers;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetIntervalDecimal", nValueReferences));
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetIntervalFraction", nValueReferences));
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)shifts;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetShiftDecimal", nValueReferences));
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3GetShiftFraction", nValueReferences));
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                  const fmi3Float64 intervals[]) {
    (void)valueReferences;
    (void)intervals;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetIntervalDecimal", nValueReferences));
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetIntervalFraction", nValueReferences));
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                               const fmi3Float64 shifts[]) {
    (void)valueReferences;
    (void)shifts;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetShiftDecimal", nValueReferences));
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)valueReferences;
    (void)counters;
    (void)resolutions;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi3SetShiftFraction", nValueReferences));
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) { return fmi3_not_offered(instance, "fmi3EvaluateDiscreteStates"); }

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate, fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged, fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    lsm_status status = lsm_update_discrete_states(INSTANCE);
    /* a purely continuous model: nothing discrete changes, no time event is scheduled */
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return STATUS(status);
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { return STATUS(lsm_enter_continuous_time_mode(INSTANCE)); }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode) *enterEventMode = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    return STATUS(lsm_completed_integrator_step(INSTANCE));
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) { return STATUS(lsm_set_time(INSTANCE, time)); }

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[], size_t nContinuousStates) {
    return STATUS(lsm_set_states(INSTANCE, continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[], size_t nContinuousStates) {
    return STATUS(lsm_get_derivatives(INSTANCE, derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators) {
    return STATUS(lsm_get_event_indicators(INSTANCE, eventIndicators, nEventIndicators));
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates) {
    return STATUS(lsm_get_states(INSTANCE, continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates) {
    return STATUS(lsm_get_nominals(INSTANCE, nominals, nContinuousStates));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    if (instance == NULL || nEventIndicators == NULL) return fmi3Error;
    *nEventIndicators = lsm_number_of_event_indicators();
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    if (instance == NULL || nContinuousStates == NULL) return fmi3Error;
    *nContinuousStates = lsm_number_of_states();
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) { return fmi3_not_offered(instance, "fmi3EnterStepMode (no event mode)"); }

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    (void)valueReferences;
    (void)nValueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    return fmi3_not_offered(instance, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    double reached = 0.0;
    lsm_status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (instance == NULL) return fmi3Error;
    /* events are handled inside the step, by the embedded solver */
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    status = lsm_do_step(INSTANCE, currentCommunicationPoint, communicationStepSize, &reached);
    if (lastSuccessfulTime) *lastSuccessfulTime = reached;
    return STATUS(status);
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference, fmi3Float64 activationTime) {
    (void)clockReference;
    (void)activationTime;
    return fmi3_not_offered(instance, "fmi3ActivateModelPartition");
}
