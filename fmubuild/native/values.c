/*
 * The get and set calls of the launcher's core (launcher.h): fmi2Get/fmi2Set of Real, Integer, Boolean and
 * String. The arrays are checked, and fmi2SetString's strings (not NULL, UTF-8) before the slave sees any
 * of them, so a refused call changes nothing; values reach the slave's get_<type>/set_<type> as lists.
 * Real port values the slave shares (ports.h) are set and got in C while its flags allow it.
 */
#include "core.h"
#include "text.h"

#include <stdint.h>

static int arrays_given(Instance *inst, const char *function, size_t n, const void *vr, const void *values)
{
    if (n == 0 || (vr != NULL && values != NULL))
        return 1;
    REFUSE(inst, fmi2Error, "%s: %s is NULL with n = %zu", function,
           vr == NULL ? "the value reference array vr[]" : "the value array", n);
    return 0;
}

/* [vr[0], ..., vr[n-1]] as Python ints, unsigned as FMI's value references are */
static PyObject *references(const fmi2ValueReference vr[], size_t n)
{
    PyObject *list = n <= PY_SSIZE_T_MAX ? py.PyList_New((Py_ssize_t)n) : NULL;
    for (size_t i = 0; list != NULL && i < n; i++) {
        PyObject *v = py.PyLong_FromUnsignedLong(vr[i]);
        if (v == NULL || py.PyList_SetItem(list, (Py_ssize_t)i, v) != 0)
            clear(&list);
    }
    return list;
}

static PyObject *value_of(enum kind k, const void *values, size_t i)
{
    switch (k) {
    case REAL: return py.PyFloat_FromDouble(((const fmi2Real *)values)[i]);
    case INTEGER: return py.PyLong_FromLong(((const fmi2Integer *)values)[i]);
    case BOOLEAN: return py.PyBool_FromLong(((const fmi2Boolean *)values)[i]);
    default: return py.PyUnicode_FromString(((const fmi2String *)values)[i]);
    }
}

fmi2Status sarc_set_values(fmi2Component c, const char *function, enum kind k, const fmi2ValueReference vr[], size_t n,
                             const void *values)
{
    Instance *inst = live(c, function);
    if (inst == NULL || !arrays_given(inst, function, n, vr, values))
        return fmi2Error;
    /* inputs into the shared port block: the slave takes them at the start of its next call */
    if (k == REAL && sarc_ports_set(&inst->ports, vr, n, values))
        return fmi2OK;
    if (k == STRING) {
        /* refused before the slave is called, so nothing of the call is applied */
        for (size_t i = 0; i < n; i++) {
            const char *s = ((const fmi2String *)values)[i];
            if (s == NULL)
                return REFUSE(inst, fmi2Error, "%s: the value of value reference %u (element %zu) is a NULL char*; "
                              "give a string (\"\" for an empty one)", function, (unsigned)vr[i], i);
            long at = sarc_utf8_error(s);
            if (at >= 0)
                return REFUSE(inst, fmi2Error, "%s: the value of value reference %u (element %zu) is not valid UTF-8 "
                              "(byte 0x%02X at offset %ld); FMI 2.0 strings are UTF-8", function, (unsigned)vr[i], i,
                              (unsigned)(unsigned char)s[at], at);
        }
    }
    if (n == 0)
        return fmi2OK;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *list = py.PyList_New((Py_ssize_t)n);
    for (size_t i = 0; list != NULL && i < n; i++) {
        PyObject *v = value_of(k, values, i);
        if (v == NULL || py.PyList_SetItem(list, (Py_ssize_t)i, v) != 0)
            clear(&list);
    }
    enum method m = (enum method)((int)M_SET_REAL + (int)k);
    return finish(inst, gil, call(inst, m, 2, references(vr, n), list, NULL), m);
}

/* The slave's answer to a get, stored in out[i]; 0 with an exception set, or -1 (refused in *why) */
static int store(enum kind k, PyObject *item, void *out, size_t i, char **why, fmi2ValueReference vr)
{
    switch (k) {
    case REAL: {
        double v = py.PyFloat_AsDouble(item);
        if (v == -1.0 && py.PyErr_Occurred())
            return 0;
        ((fmi2Real *)out)[i] = v;
        return 1;
    }
    case INTEGER: {
        long v = py.PyLong_AsLong(item);
        if (v == -1 && py.PyErr_Occurred())
            return 0;
        if (v < INT32_MIN || v > INT32_MAX) {
            *why = sarc_format("the value %ld of value reference %u is outside the range of an fmi2Integer (32 bits)",
                               v, (unsigned)vr);
            return -1;
        }
        ((fmi2Integer *)out)[i] = (fmi2Integer)v;
        return 1;
    }
    case BOOLEAN: {
        int v = py.PyObject_IsTrue(item);
        if (v < 0)
            return 0;
        ((fmi2Boolean *)out)[i] = v ? fmi2True : fmi2False;
        return 1;
    }
    default: {
        Py_ssize_t len;
        const char *s = py.PyUnicode_AsUTF8AndSize(item, &len);
        if (s == NULL)
            return 0;
        ((fmi2String *)out)[i] = s; /* alive while inst->strings holds the list */
        return 1;
    }
    }
}

fmi2Status sarc_get_values(fmi2Component c, const char *function, enum kind k, const fmi2ValueReference vr[], size_t n,
                             void *out)
{
    Instance *inst = live(c, function);
    if (inst == NULL || !arrays_given(inst, function, n, vr, out))
        return fmi2Error;
    if (n == 0 || (k == REAL && sarc_ports_get(&inst->ports, vr, n, out)))
        return fmi2OK;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    enum method m = (enum method)((int)M_GET_REAL + (int)k);
    PyObject *r = call(inst, m, 1, references(vr, n), NULL, NULL);
    if (r == NULL)
        return finish(inst, gil, NULL, m);
    Py_ssize_t got = py.PyList_Size(r);
    char *why = NULL;
    int ok = 1;
    if (got != (Py_ssize_t)n) {
        py.PyErr_Clear();
        why = got < 0 ? sarc_format("the slave's %s returned no list", METHOD[m])
                      : sarc_format("the slave's %s returned %zd values for %zu value references", METHOD[m], got, n);
        ok = -1;
    }
    for (size_t i = 0; ok == 1 && i < n; i++)
        ok = store(k, py.PyList_GetItem(r, (Py_ssize_t)i), out, i, &why, vr[i]);
    if (ok == 0) {
        py.Py_DecRef(r);
        return finish(inst, gil, NULL, m);
    }
    if (ok < 0) {
        py.Py_DecRef(r);
        drain(inst);
        py.PyGILState_Release(gil);
        return REFUSE(inst, fmi2Fatal, "%s: %s", function, why != NULL ? why : "out of memory");
    }
    if (k == STRING) {
        clear(&inst->strings);
        py.Py_IncRef(r);
        inst->strings = r;
    }
    return finish(inst, gil, r, m);
}
