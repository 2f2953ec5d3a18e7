/* FMI 2.0 entry points (Model Exchange and Co-Simulation) over the lapsim runtime.
 * Only type and status translation lives here; the behaviour is in lapsim_core.c. */
#include <stdlib.h>

#include "fmi2Functions.h"
#include "lapsim_core.h"

typedef struct {
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment environment;
    double last_successful_time;
} fmi2_host;

static void fmi2_log(void *environment, const char *instance_name, int status, const char *category, const char *message) {
    fmi2_host *host = (fmi2_host *)environment;
    char escaped[1024];
    size_t i = 0;
    if (host == NULL || host->logger == NULL) return;
    /* The message is a printf format for the host. Some hosts format it, some print it as
     * it is: with every '%' doubled and no arguments, both show the text. */
    for (; *message != '\0' && i + 2 < sizeof escaped; message++) {
        if (*message == '%') escaped[i++] = '%';
        escaped[i++] = *message;
    }
    escaped[i] = '\0';
    host->logger(host->environment, instance_name, (fmi2Status)status, category, escaped);
}

#define INSTANCE ((lsm_instance *)c)
#define STATUS(expression) ((fmi2Status)(expression))

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories, const fmi2String categories[]) {
    (void)nCategories;
    (void)categories;
    if (c == NULL) return fmi2Error;
    lsm_set_logging(INSTANCE, loggingOn);
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID, fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean loggingOn) {
    lsm_instance *inst;
    fmi2_host *host;
    (void)fmuResourceLocation;
    (void)visible;
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) return NULL;
    host = (fmi2_host *)calloc(1, sizeof(fmi2_host));
    if (host == NULL) return NULL;
    if (functions != NULL) {
        host->logger = functions->logger;
        host->environment = functions->componentEnvironment;
    }
    inst = lsm_instantiate(instanceName, fmuGUID, fmuType == fmi2ModelExchange ? LSM_MODEL_EXCHANGE : LSM_CO_SIMULATION,
                           fmi2_log, host, loggingOn);
    if (inst == NULL) free(host);
    return inst;
}

void fmi2FreeInstance(fmi2Component c) {
    if (c == NULL) return;
    free(lsm_environment(INSTANCE));
    lsm_free(INSTANCE);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    (void)stopTimeDefined;
    (void)stopTime;
    return STATUS(lsm_setup(INSTANCE, toleranceDefined ? tolerance : 0.0, startTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return STATUS(lsm_enter_initialization(INSTANCE)); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return STATUS(lsm_exit_initialization(INSTANCE)); }
fmi2Status fmi2Terminate(fmi2Component c) { return STATUS(lsm_terminate(INSTANCE)); }
fmi2Status fmi2Reset(fmi2Component c) { return STATUS(lsm_reset(INSTANCE)); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    size_t i;
    if (c == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (lsm_get_float64(INSTANCE, "fmi2GetReal", vr[i], &value[i]) != LSM_OK) return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    if (c == NULL) return fmi2Error;
    if (nvr > 0 && (vr == NULL || value == NULL)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        if (lsm_set_float64(INSTANCE, "fmi2SetReal", vr[i], value[i]) != LSM_OK) return fmi2Error;
    }
    return fmi2OK;
}

/* The model has Real variables only: any Integer, Boolean or String reference is unknown. */
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2GetInteger", nvr));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2GetBoolean", nvr));
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2GetString", nvr));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2SetInteger", nvr));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2SetBoolean", nvr));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    (void)vr;
    (void)value;
    return STATUS(lsm_no_variables_of_type(INSTANCE, "fmi2SetString", nvr));
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { return STATUS(lsm_get_state(INSTANCE, FMUstate)); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) { return STATUS(lsm_set_state(INSTANCE, FMUstate)); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) { return STATUS(lsm_free_state(INSTANCE, FMUstate)); }

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    if (c == NULL || size == NULL) return fmi2Error;
    *size = lsm_serialized_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    return STATUS(lsm_serialize(INSTANCE, FMUstate, (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size, fmi2FMUstate *FMUstate) {
    return STATUS(lsm_deserialize(INSTANCE, (const unsigned char *)serializedState, size, FMUstate));
}

static fmi2Status fmi2_not_offered(fmi2Component c, const char *function) {
    if (c == NULL) return fmi2Error;
    lsm_log_error(INSTANCE, function, "not offered by this FMU (see the capability flags)");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    (void)vUnknown_ref;
    (void)nUnknown;
    (void)vKnown_ref;
    (void)nKnown;
    (void)dvKnown;
    (void)dvUnknown;
    return fmi2_not_offered(c, "fmi2GetDirectionalDerivative");
}

/* ---- Model Exchange ---- */

fmi2Status fmi2EnterEventMode(fmi2Component c) { return STATUS(lsm_enter_event_mode(INSTANCE)); }

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    lsm_status status = lsm_update_discrete_states(INSTANCE);
    if (eventInfo != NULL) {
        /* a purely continuous model: nothing discrete changes, no time event is scheduled */
        eventInfo->newDiscreteStatesNeeded = fmi2False;
        eventInfo->terminateSimulation = fmi2False;
        eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
        eventInfo->valuesOfContinuousStatesChanged = fmi2False;
        eventInfo->nextEventTimeDefined = fmi2False;
        eventInfo->nextEventTime = 0.0;
    }
    return STATUS(status);
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) { return STATUS(lsm_enter_continuous_time_mode(INSTANCE)); }

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint;
    if (enterEventMode) *enterEventMode = fmi2False;
    if (terminateSimulation) *terminateSimulation = fmi2False;
    return STATUS(lsm_completed_integrator_step(INSTANCE));
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) { return STATUS(lsm_set_time(INSTANCE, time)); }
fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) { return STATUS(lsm_set_states(INSTANCE, x, nx)); }
fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) { return STATUS(lsm_get_derivatives(INSTANCE, derivatives, nx)); }
fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    return STATUS(lsm_get_event_indicators(INSTANCE, eventIndicators, ni));
}
fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) { return STATUS(lsm_get_states(INSTANCE, x, nx)); }
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    return STATUS(lsm_get_nominals(INSTANCE, x_nominal, nx));
}

/* ---- Co-Simulation ---- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fmi2_not_offered(c, "fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr;
    (void)nvr;
    (void)order;
    (void)value;
    return fmi2_not_offered(c, "fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    double reached = 0.0;
    lsm_status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    status = lsm_do_step(INSTANCE, currentCommunicationPoint, communicationStepSize, &reached);
    ((fmi2_host *)lsm_environment(INSTANCE))->last_successful_time = reached;
    return STATUS(status);
}

fmi2Status fmi2CancelStep(fmi2Component c) { return fmi2_not_offered(c, "fmi2CancelStep (doStep never returns pending)"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)s;
    (void)value;
    return fmi2_not_offered(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2LastSuccessfulTime) return fmi2_not_offered(c, "fmi2GetRealStatus (only fmi2LastSuccessfulTime)");
    *value = ((fmi2_host *)lsm_environment(INSTANCE))->last_successful_time;
    return fmi2OK;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    (void)s;
    (void)value;
    return fmi2_not_offered(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    if (c == NULL || value == NULL) return fmi2Error;
    if (s != fmi2Terminated) return fmi2_not_offered(c, "fmi2GetBooleanStatus (only fmi2Terminated)");
    *value = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)s;
    (void)value;
    return fmi2_not_offered(c, "fmi2GetStringStatus");
}
