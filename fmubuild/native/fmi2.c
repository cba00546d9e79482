/*
 * The FMI 2.0 co-simulation entry points of the launcher: each one line into its core (launcher.h), in the
 * manner of the Reference FMUs' fmi2Functions.c.
 */
#include "launcher.h"

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{ return sarc_instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible, loggingOn); }

void fmi2FreeInstance(fmi2Component c) { sarc_free_instance(c); }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t n, const fmi2String categories[])
{ return sarc_debug_logging(c, loggingOn, n, categories); }

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{ return sarc_setup(c, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime); }

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return sarc_no_argument(c, "fmi2EnterInitializationMode", M_ENTER); }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return sarc_no_argument(c, "fmi2ExitInitializationMode", M_EXIT); }
fmi2Status fmi2Terminate(fmi2Component c) { return sarc_no_argument(c, "fmi2Terminate", M_TERMINATE); }
fmi2Status fmi2Reset(fmi2Component c) { return sarc_reset(c); }

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{ return sarc_get_values(c, "fmi2GetReal", REAL, vr, n, v); }
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{ return sarc_get_values(c, "fmi2GetInteger", INTEGER, vr, n, v); }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
{ return sarc_get_values(c, "fmi2GetBoolean", BOOLEAN, vr, n, v); }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{ return sarc_get_values(c, "fmi2GetString", STRING, vr, n, v); }
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{ return sarc_set_values(c, "fmi2SetReal", REAL, vr, n, v); }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
{ return sarc_set_values(c, "fmi2SetInteger", INTEGER, vr, n, v); }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
{ return sarc_set_values(c, "fmi2SetBoolean", BOOLEAN, vr, n, v); }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{ return sarc_set_values(c, "fmi2SetString", STRING, vr, n, v); }

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s) { return sarc_get_state(c, s); }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { return sarc_set_state(c, s); }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s) { return sarc_free_state(c, s); }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size)
{ return sarc_serialized_size(c, s, size); }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size)
{ return sarc_serialize(c, s, b, size); }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s)
{ return sarc_deserialize(c, b, size, s); }

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vu[], size_t nu,
                                        const fmi2ValueReference vk[], size_t nk, const fmi2Real dvk[], fmi2Real dvu[])
{
    (void)vu, (void)nu, (void)vk, (void)nk, (void)dvk, (void)dvu;
    return sarc_unsupported(c, "fmi2GetDirectionalDerivative", fmi2Error,
                       "FMI function not supported: fmi2GetDirectionalDerivative", "");
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[])
{
    (void)vr, (void)n, (void)order, (void)v;
    return sarc_unsupported(c, "fmi2SetRealInputDerivatives", fmi2Error,
                       "FMI function not supported: fmi2SetRealInputDerivatives", "");
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[])
{
    (void)vr, (void)n, (void)order, (void)v;
    return sarc_unsupported(c, "fmi2GetRealOutputDerivatives", fmi2Error,
                       "FMI function not supported: fmi2GetRealOutputDerivatives", "");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{ (void)noSetFMUStatePriorToCurrentPoint; return sarc_step(c, t, h); }
fmi2Status fmi2CancelStep(fmi2Component c)
{ return sarc_unsupported(c, "fmi2CancelStep", fmi2Error, "FMI function not supported: fmi2CancelStep", ""); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
{ (void)k; return sarc_unsupported(c, "fmi2GetStatus", fmi2Error, "FMI function not supported: fmi2GetStatus", v); }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) { return sarc_real_status(c, k, v); }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{ (void)k; return sarc_unsupported(c, "fmi2GetIntegerStatus", fmi2Discard, "FMI function not supported: fmi2GetIntegerStatus", v); }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{ return sarc_boolean_status(c, k, v); }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{ (void)k; return sarc_unsupported(c, "fmi2GetStringStatus", fmi2Discard, "FMI function not supported: fmi2GetStringStatus", v); }
