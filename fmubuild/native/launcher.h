/*
 * The launcher's core (launcher.c), as the FMI 2.0 entry points (fmi2.c) call it: one function per kind of
 * call, each checking its arguments, calling the Python slave with the GIL held and returning the status.
 */
#ifndef SARC_LAUNCHER_H
#define SARC_LAUNCHER_H

#include "fmi2/fmi2Functions.h"

enum method {
    M_SETUP, M_ENTER, M_EXIT, M_TERMINATE, M_STEP, M_GET_STATE, M_SET_STATE,
    M_GET_REAL, M_GET_INTEGER, M_GET_BOOLEAN, M_GET_STRING, M_SET_REAL, M_SET_INTEGER, M_SET_BOOLEAN, M_SET_STRING,
    M_COUNT
};

enum kind { REAL, INTEGER, BOOLEAN, STRING };

fmi2Component sarc_instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
    const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging);
void sarc_free_instance(fmi2Component c);
fmi2Status sarc_no_argument(fmi2Component c, const char *function, enum method m);
fmi2Status sarc_setup(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_defined,
    fmi2Real stop);
fmi2Status sarc_step(fmi2Component c, fmi2Real t, fmi2Real h);
fmi2Status sarc_set_values(fmi2Component c, const char *function, enum kind k, const fmi2ValueReference vr[], size_t n,
    const void *values);
fmi2Status sarc_get_values(fmi2Component c, const char *function, enum kind k, const fmi2ValueReference vr[], size_t n,
    void *out);
fmi2Status sarc_get_state(fmi2Component c, fmi2FMUstate *s);
fmi2Status sarc_set_state(fmi2Component c, fmi2FMUstate s);
fmi2Status sarc_free_state(fmi2Component c, fmi2FMUstate *s);
fmi2Status sarc_serialized_size(fmi2Component c, fmi2FMUstate s, size_t *size);
fmi2Status sarc_serialize(fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size);
fmi2Status sarc_deserialize(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *s);
fmi2Status sarc_reset(fmi2Component c);
fmi2Status sarc_debug_logging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]);
fmi2Status sarc_unsupported(fmi2Component c, const char *function, fmi2Status status, const char *text, const void *out);
fmi2Status sarc_real_status(fmi2Component c, fmi2StatusKind kind, fmi2Real *value);
fmi2Status sarc_boolean_status(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *value);

#endif
