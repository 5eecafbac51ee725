/* eha_fw_fmu.c - the firmware tick (eha_controller.c) behind the FMI 3.0 co-simulation API:
 * a virtual ECU. One doStep is one control period (EHA_CONTROL_PERIOD_US): the inputs set
 * before it are the HAL's reads of that tick (the ADC status and counts, the speed status and
 * speed), eha_step runs once, and the outputs are the firmware's outputs after it (digipot
 * code, gates, energy-manager state, fault word, speed bin, force command, the estimate).
 *
 * The variables, their value references and their get/set code are generated from one list
 * (tools/fmi/firmware_fmu.py: VARIABLES) into eha_fw_fmu_slots.h and eha_fw_fmu_vars.h; the FMI
 * functions this model does not support (model exchange, scheduled execution, FMU state,
 * derivatives, the other types) are generated into eha_fw_fmu_unsupported.c, each answering
 * fmi3Error. No allocation after instantiation, no Python, no I/O. */
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "eha_controller.h"
#include "eha_firmware.h"
#include "eha_fw_fmu_slots.h"

typedef struct {
    eha_controller_t ctl;
    int32_t in[EHA_FMU_N_IN];        /* the inputs by slot (eha_fw_fmu_vars.h) */
    int32_t policy;
    double time_s;
    int32_t steps;
    int32_t initialised;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log;
} Instance;

#include "eha_fw_fmu_vars.h"

#define PERIOD_S ((double)EHA_CONTROL_PERIOD_US * 1e-6)

static fmi3Status fail(Instance *s, const char *message) {
    if (s->log != NULL) {
        s->log(s->env, fmi3Error, "logStatusError", message);
    }
    return fmi3Error;
}

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    (void)instance; (void)loggingOn; (void)nCategories; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)instanceName; (void)resourcePath; (void)visible; (void)loggingOn; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (instantiationToken == NULL || strcmp(instantiationToken, EHA_FMU_TOKEN) != 0) {
        if (logMessage != NULL) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError", "instantiation token mismatch");
        }
        return NULL;
    }
    if (eventModeUsed) {
        if (logMessage != NULL) {
            logMessage(instanceEnvironment, fmi3Error, "logStatusError", "event mode is not supported");
        }
        return NULL;
    }
    Instance *s = calloc(1, sizeof *s);
    if (s == NULL) {
        return NULL;
    }
    s->env = instanceEnvironment;
    s->log = logMessage;
    fmu_start_values(s);
    (void)eha_init(&s->ctl, s->policy);
    return s;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Instance *s = instance;
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    s->time_s = startTime;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Instance *s = instance;
    if (eha_init(&s->ctl, s->policy) != 0) {
        return fail(s, "policy: expected 0 (LQG), 1 (paper rule) or 2 (passive)");
    }
    s->initialised = 1;
    s->steps = 0;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) { (void)instance; return fmi3OK; }

fmi3Status fmi3Terminate(fmi3Instance instance) { (void)instance; return fmi3OK; }

fmi3Status fmi3Reset(fmi3Instance instance) {
    Instance *s = instance;
    fmu_start_values(s);
    (void)eha_init(&s->ctl, s->policy);
    s->initialised = 0;
    s->time_s = 0.0;
    s->steps = 0;
    return fmi3OK;
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Instance *s = instance;
    (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = currentCommunicationPoint;
    if (!s->initialised) {
        return fail(s, "doStep before initialisation");
    }
    double d = communicationStepSize - PERIOD_S;
    if (d > 1e-12 * PERIOD_S || d < -1e-12 * PERIOD_S) {
        return fail(s, "step size: one doStep is one control period (EHA_CONTROL_PERIOD_US)");
    }
    fmu_step(s);
    s->steps += 1;
    s->time_s = currentCommunicationPoint + communicationStepSize;
    *lastSuccessfulTime = s->time_s;
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Int32 values[], size_t nValues) {
    Instance *s = instance;
    if (nValues != nValueReferences) {
        return fail(s, "fmi3GetInt32: nValues != nValueReferences");
    }
    for (size_t i = 0; i < nValueReferences; i++) {
        if (fmu_get_int32(s, valueReferences[i], &values[i]) != 0) {
            return fail(s, "fmi3GetInt32: not an Int32 variable");
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Int32 values[], size_t nValues) {
    Instance *s = instance;
    if (nValues != nValueReferences) {
        return fail(s, "fmi3SetInt32: nValues != nValueReferences");
    }
    for (size_t i = 0; i < nValueReferences; i++) {
        if (fmu_set_int32(s, valueReferences[i], values[i]) != 0) {
            return fail(s, "fmi3SetInt32: not an Int32 input or parameter, or a value out of its range");
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues) {
    Instance *s = instance;
    if (nValues != nValueReferences) {
        return fail(s, "fmi3GetFloat64: nValues != nValueReferences");
    }
    for (size_t i = 0; i < nValueReferences; i++) {
        if (fmu_get_float64(s, valueReferences[i], &values[i]) != 0) {
            return fail(s, "fmi3GetFloat64: not a Float64 variable");
        }
    }
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Boolean values[], size_t nValues) {
    Instance *s = instance;
    if (nValues != nValueReferences) {
        return fail(s, "fmi3GetBoolean: nValues != nValueReferences");
    }
    for (size_t i = 0; i < nValueReferences; i++) {
        if (fmu_get_boolean(s, valueReferences[i], &values[i]) != 0) {
            return fail(s, "fmi3GetBoolean: not a Boolean variable");
        }
    }
    return fmi3OK;
}
