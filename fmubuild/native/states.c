/*
 * FMU states in the launcher's core (launcher.h): fmi2Get/Set/FreeFMUstate and their serialization. A
 * state holds what the slave's _get_fmu_state returned; its bytes come from the class's
 * _fmu_state_to_bytes and go back through _fmu_state_from_bytes, after the class's state_problem (when it
 * has one) has looked at them. A state the host passes back to fmi2GetFMUstate is reused.
 */
#include "core.h"
#include "text.h"

#include <stdlib.h>
#include <string.h>

#define STATE_MAGIC 0x53544154u /* "STAT": tells our states from NULL, freed or foreign pointers */

typedef struct {
    unsigned magic;
    PyObject *value; /* what the slave's _get_fmu_state returned */
} State;

static State *state_of(Instance *inst, const char *function, fmi2FMUstate s)
{
    State *state = s;
    if (state == NULL || state->magic != STATE_MAGIC) {
        REFUSE(inst, fmi2Error, "%s: %s FMUstate, not one made by fmi2GetFMUstate or fmi2DeSerializeFMUstate", function,
               state == NULL ? "a NULL" : "an unknown");
        return NULL;
    }
    return state;
}

/* value (a new reference) into *s: the state the host passed back is reused (FMI 2.0: a non-NULL *s is a
 * state of this FMU given back to be overwritten), else a new one is made. */
static fmi2Status keep_state(Instance *inst, const char *function, fmi2FMUstate *s, PyObject *value)
{
    State *state = *s;
    if (state != NULL) {
        if (state_of(inst, function, state) == NULL) {
            py.Py_DecRef(value);
            return fmi2Error;
        }
        py.Py_DecRef(state->value);
    } else if ((state = malloc(sizeof *state)) == NULL) {
        py.Py_DecRef(value);
        return REFUSE(inst, fmi2Error, "%s: out of memory for the FMUstate", function);
    }
    state->magic = STATE_MAGIC;
    state->value = value;
    *s = state;
    return fmi2OK;
}

fmi2Status sarc_get_state(fmi2Component c, fmi2FMUstate *s)
{
    Instance *inst = given(live(c, "fmi2GetFMUstate"), "fmi2GetFMUstate", s, "the FMUstate pointer");
    if (inst == NULL)
        return fmi2Error;
    if (*s != NULL && state_of(inst, "fmi2GetFMUstate", *s) == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *value = call(inst, M_GET_STATE, 0, NULL, NULL, NULL);
    if (value == NULL)
        return finish(inst, gil, NULL, M_GET_STATE);
    fmi2Status st = keep_state(inst, "fmi2GetFMUstate", s, value);
    drain(inst);
    py.PyGILState_Release(gil);
    return st;
}

fmi2Status sarc_set_state(fmi2Component c, fmi2FMUstate s)
{
    Instance *inst = live(c, "fmi2SetFMUstate");
    State *state = inst != NULL ? state_of(inst, "fmi2SetFMUstate", s) : NULL;
    if (state == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    py.Py_IncRef(state->value);
    return finish(inst, gil, call(inst, M_SET_STATE, 1, state->value, NULL, NULL), M_SET_STATE);
}

fmi2Status sarc_free_state(fmi2Component c, fmi2FMUstate *s)
{
    Instance *inst = instance(c, "fmi2FreeFMUstate");
    if (inst == NULL)
        return fmi2Error;
    if (s == NULL || *s == NULL) /* FMI 2.0: a NULL state is ignored */
        return fmi2OK;
    State *state = state_of(inst, "fmi2FreeFMUstate", *s);
    if (state == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    py.Py_DecRef(state->value);
    py.PyGILState_Release(gil);
    state->magic = 0;
    free(state);
    *s = NULL;
    return fmi2OK;
}

/* The state's bytes (class method _fmu_state_to_bytes), a new reference, or NULL with an exception set or,
 * when the slave returned no bytes, *why. With the GIL. */
static PyObject *state_bytes(Instance *inst, State *state, char **data, size_t *size, char **why)
{
    PyObject *f = py.PyObject_GetAttrString(inst->cls, "_fmu_state_to_bytes");
    PyObject *b = f != NULL ? py.PyObject_CallFunctionObjArgs(f, state->value, NULL) : NULL;
    if (f != NULL)
        py.Py_DecRef(f);
    Py_ssize_t n = 0;
    if (b != NULL && py.PyBytes_AsStringAndSize(b, data, &n) != 0) {
        py.PyErr_Clear();
        *why = sarc_format("the class's _fmu_state_to_bytes returned no bytes");
        py.Py_DecRef(b);
        return NULL;
    }
    *size = (size_t)n;
    return b;
}

fmi2Status sarc_serialized_size(fmi2Component c, fmi2FMUstate s, size_t *size)
{
    Instance *inst = given(live(c, "fmi2SerializedFMUstateSize"), "fmi2SerializedFMUstateSize", size, "the size pointer");
    if (inst == NULL)
        return fmi2Error;
    State *state = state_of(inst, "fmi2SerializedFMUstateSize", s);
    if (state == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    char *data, *why = NULL;
    PyObject *b = state_bytes(inst, state, &data, size, &why);
    if (b == NULL && why == NULL)
        return finish(inst, gil, NULL, M_GET_STATE);
    fmi2Status st = b != NULL ? fmi2OK : fmi2Fatal;
    if (b != NULL)
        py.Py_DecRef(b);
    drain(inst);
    py.PyGILState_Release(gil);
    return why == NULL ? st : REFUSE(inst, fmi2Fatal, "fmi2SerializedFMUstateSize: %s", why);
}

fmi2Status sarc_serialize(fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size)
{
    Instance *inst = given(live(c, "fmi2SerializeFMUstate"), "fmi2SerializeFMUstate", bytes, "the byte array");
    if (inst == NULL)
        return fmi2Error;
    State *state = state_of(inst, "fmi2SerializeFMUstate", s);
    if (state == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    char *data, *why = NULL;
    size_t n = 0;
    PyObject *b = state_bytes(inst, state, &data, &n, &why);
    if (b == NULL && why == NULL)
        return finish(inst, gil, NULL, M_GET_STATE);
    if (b != NULL && n == size)
        memcpy(bytes, data, n);
    else if (b != NULL)
        why = sarc_format("size = %zu bytes, but the state serializes to %zu (the size fmi2SerializedFMUstateSize "
                          "gives); nothing was written", size, n);
    if (b != NULL)
        py.Py_DecRef(b);
    drain(inst);
    py.PyGILState_Release(gil);
    return why == NULL ? fmi2OK : REFUSE(inst, fmi2Error, "fmi2SerializeFMUstate: %s", why);
}

/* The bytes are offered to the class's state_problem (BlockSlave: header, size, checksum, field encoding)
 * first: bytes that are no state of this FMU are refused with the reason, before a state is made. */
fmi2Status sarc_deserialize(fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *s)
{
    const char *function = "fmi2DeSerializeFMUstate";
    Instance *inst = given(live(c, function), function, s, "the FMUstate pointer");
    if (inst == NULL)
        return fmi2Error;
    if (bytes == NULL && size > 0)
        return REFUSE(inst, fmi2Error, "%s: the byte array is NULL with size = %zu", function, size);
    if (size > (size_t)PY_SSIZE_T_MAX)
        return REFUSE(inst, fmi2Error, "%s: size = %zu bytes is more than any state (at most %zd)", function, size,
                      (Py_ssize_t)PY_SSIZE_T_MAX);
    if (*s != NULL && state_of(inst, function, *s) == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *data = py.PyBytes_FromStringAndSize(bytes != NULL ? bytes : "", (Py_ssize_t)size);
    PyObject *check = data != NULL ? py.PyObject_GetAttrString(inst->cls, "state_problem") : NULL;
    if (data != NULL && check == NULL)
        py.PyErr_Clear(); /* a class without the check: its _fmu_state_from_bytes decides */
    PyObject *problem = check != NULL ? py.PyObject_CallFunctionObjArgs(check, data, NULL) : NULL;
    if (check != NULL)
        py.Py_DecRef(check);
    if (check != NULL && problem == NULL) {
        py.Py_DecRef(data);
        return finish(inst, gil, NULL, M_SET_STATE);
    }
    if (problem != NULL && problem != py.None) {
        Py_ssize_t len;
        const char *why = py.PyUnicode_AsUTF8AndSize(problem, &len);
        char *line = sarc_format("%s: %s", function, why != NULL ? why : "the bytes are no state of this FMU");
        py.PyErr_Clear();
        py.Py_DecRef(problem);
        py.Py_DecRef(data);
        drain(inst);
        py.PyGILState_Release(gil);
        return report(&inst->host, inst->name, fmi2Error, line);
    }
    if (problem != NULL)
        py.Py_DecRef(problem);
    PyObject *from = data != NULL ? py.PyObject_GetAttrString(inst->cls, "_fmu_state_from_bytes") : NULL;
    PyObject *value = from != NULL ? py.PyObject_CallFunctionObjArgs(from, data, NULL) : NULL;
    if (from != NULL)
        py.Py_DecRef(from);
    if (data != NULL)
        py.Py_DecRef(data);
    if (value == NULL)
        return finish(inst, gil, NULL, M_SET_STATE);
    fmi2Status st = keep_state(inst, function, s, value);
    drain(inst);
    py.PyGILState_Release(gil);
    return st;
}
