/*
 * Python for the launcher: which interpreter an FMU runs on, and the C API functions it calls.
 *
 * Every Python function is reached through dlsym, so the launcher has no undefined Python symbol (it is
 * linked with -z defs) and one binary serves every Python host from 3.10 to 3.13: the bridge calls only
 * functions of CPython's stable ABI (Py_LIMITED_API 3.10), never a macro that reads an object's layout.
 * Python.h gives the types only.
 */
#ifndef SARC_PYTHON_H
#define SARC_PYTHON_H

#ifndef Py_LIMITED_API
#define Py_LIMITED_API 0x030A0000
#endif
#define PY_SSIZE_T_CLEAN
#include <Python.h>

/* the stable-ABI functions the bridge calls */
#define SARC_PY_FUNCTIONS(X)                                                                        \
    X(PyGILState_Ensure) X(PyGILState_Release) X(Py_IncRef) X(Py_DecRef)                            \
    X(PyList_New) X(PyList_SetItem) X(PyList_GetItem) X(PyList_Size) X(PyList_Insert)               \
    X(PyList_SetSlice) X(PySequence_Contains) X(PyLong_FromUnsignedLong) X(PyLong_FromLong)          \
    X(PyLong_AsLong) X(PyFloat_FromDouble) X(PyFloat_AsDouble) X(PyBool_FromLong) X(PyObject_IsTrue)  \
    X(PyObject_GetAttrString) X(PyObject_CallFunctionObjArgs) X(PyObject_Call) X(PyObject_Type)     \
    X(PyObject_Repr) X(PyTuple_New) X(PyTuple_GetItem) X(PyDict_New) X(PyDict_SetItemString) X(PyUnicode_FromString)    \
    X(PyUnicode_DecodeFSDefault) X(PyUnicode_AsUTF8AndSize) X(PyBytes_FromStringAndSize)            \
    X(PyBytes_AsStringAndSize) X(PyErr_Occurred) X(PyErr_Fetch) X(PyErr_NormalizeException)          \
    X(PyErr_Clear) X(PyErr_Restore) X(PyErr_SetString) X(PyImport_ImportModule) X(PySys_GetObject)          \
    X(PyByteArray_AsString) X(PyByteArray_Size)

struct sarc_python {
#define X(name) __typeof__(&name) name;
    SARC_PY_FUNCTIONS(X)
#undef X
    PyObject *None;
    PyObject *ByteArrayType; /* &PyByteArray_Type */
    PyObject **RuntimeError; /* &PyExc_RuntimeError */
};

/* filled by sarc_python_start() */
extern struct sarc_python py;

/* Python, started for the launcher in dir (the folder of its file, holding the bundled runtime python/):
 * the interpreter of the process when there is one (a Python host), else the library named by
 * $SARC_FMU_LIBPYTHON, else the bundled runtime, initialized isolated; never another. 1 when py is ready
 * and the GIL is free; 0 and *error (allocated: the cause and the remedy) when not. Call once. */
int sarc_python_start(const char *dir, char **error);

#endif
