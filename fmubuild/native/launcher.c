/*
 * The core of the native binary of a pythonfmu FMU (binaries/linux64/<modelIdentifier>.so): every FMI 2.0
 * co-simulation function, in C, calling the FMU's Python slave (a pythonfmu Fmi2Slave) through the
 * CPython C API. It loads in any host: a Python host (fmpy) lends its interpreter; in a C host (FMI
 * Library, libcosim, a plain C program) python.c starts the runtime the FMU carries.
 *
 * What it calls on the slave is pythonfmu 0.7.0's Python API: the class named like the model identifier
 * in the script resources/slavemodule.txt names, constructed with instance_name, resources (the folder)
 * and visible; setup_experiment(start, stop|None, tolerance|None), enter_/exit_initialization_mode(),
 * do_step(t, h) -> bool, terminate(), get_<type>(vrs) -> list, set_<type>(vrs, values),
 * _get_fmu_state(), _set_fmu_state(state), and on the class _fmu_state_to_bytes and
 * _fmu_state_from_bytes; fmi2Reset constructs the class again. The messages the slave queues on its
 * log_queue (pythonfmu.logmsg.LogMsg: status, category, msg) go to the host's logger after every call
 * while debug logging is on, filtered by the categories fmi2SetDebugLogging names. A Python exception
 * is fmi2Fatal and the line "Fatal py exception encountered: [<method>] <repr>"; do_step returning False
 * is fmi2Discard.
 *
 * Before the slave is called, every argument is checked: the resource URI (decoded per RFC 3986), the
 * instance name, the GUID the build recorded (resources/GUID_FILE), the FMU type, NULL pointers and
 * arrays, strings that are not UTF-8, states and their sizes. Those refusals are logged whatever the
 * logging setting (docs/errors.md, "What the launcher checks").
 *
 * This is the core the entry points of fmi2.c call, one line each (launcher.h). A call takes the GIL
 * (PyGILState_Ensure) for its duration, so any thread may call, and instances of several FMUs share one
 * interpreter.
 */
#define _GNU_SOURCE 1
#include "python.h"
#include "text.h"

#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "launcher.h"

#ifndef GUID_FILE /* the file of resources/ where the build records the FMU's GUID (fmubuild.launcher) */
#error "compile with -DGUID_FILE=..."
#endif
#ifndef LAUNCH_FILE /* the file of resources/ naming the module of fmus/fmi/launch.py in the FMU's package */
#error "compile with -DLAUNCH_FILE=..."
#endif

/* ---- the process: the launcher's file, Python ---------------------------------------------------- */

static pthread_once_t start_once = PTHREAD_ONCE_INIT;
static int started;
static char *start_error; /* why Python cannot run, when it cannot */
static char *model;       /* the model identifier: this file's name without ".so" */

static void start(void)
{
    Dl_info self;
    if (dladdr((void *)&start, &self) == 0 || self.dli_fname == NULL) {
        start_error = sarc_format("dladdr cannot locate the launcher library");
        return;
    }
    char *real = realpath(self.dli_fname, NULL);
    char *dir = sarc_dirname(real != NULL ? real : self.dli_fname);
    model = sarc_stem(self.dli_fname, ".so");
    free(real);
    if (dir == NULL || model == NULL)
        start_error = sarc_format("the launcher's file name %s has no folder", self.dli_fname);
    else
        started = sarc_python_start(dir, &start_error);
    free(dir);
}

/* ---- instances ----------------------------------------------------------------------------------- */

static const char *const METHOD[M_COUNT] = {
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "terminate", "do_step",
    "_get_fmu_state", "_set_fmu_state", "get_real", "get_integer", "get_boolean", "get_string", "set_real",
    "set_integer", "set_boolean", "set_string"};


#define INSTANCE_MAGIC 0x53415243u /* "SARC": tells our instances from NULL, freed or foreign pointers */
#define STATE_MAGIC 0x53544154u    /* "STAT" */

typedef struct {
    unsigned magic;
    char *name;
    fmi2CallbackFunctions host; /* as given; logger NULL when the host gave none */
    int logging;                /* debug logging: the slave's messages reach the host */
    size_t ncategories;
    char **categories;          /* none: every category */
    PyObject *kwargs;           /* what the class is called with (again by fmi2Reset) */
    PyObject *cls, *slave, *queue;
    PyObject *methods[M_COUNT]; /* the slave's bound methods, looked up once */
    PyObject *strings;          /* the last fmi2GetString's values, alive until the next one */
    fmi2Real last_successful_time;
    fmi2Boolean terminated;     /* a step was discarded: fmi2GetBooleanStatus(fmi2Terminated) */
} Instance;

typedef struct {
    unsigned magic;
    PyObject *value; /* what the slave's _get_fmu_state returned */
} State;

/* ---- messages ------------------------------------------------------------------------------------ */

static const char *category_of(fmi2Status status)
{
    static const char *const category[] = {"logStatusOK", "logStatusWarning", "logStatusDiscard",
                                           "logStatusError", "logStatusFatal", "logStatusPending"};
    return status >= fmi2OK && status <= fmi2Pending ? category[status] : "logStatusError";
}

/* A message goes to the host's logger as the format itself, every '%' doubled, with no arguments: a printf
 * style logger prints the text exactly, and so does a host whose logger takes the message as plain text (a
 * Python ctypes callback, which cannot take C varargs, would otherwise print a bare "%s"). Without a
 * logger it goes to stderr. */
static void send(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, const char *category,
                 const char *text)
{
    if (host == NULL || host->logger == NULL) {
        fprintf(stderr, "[%s] %s: %s\n", category, name != NULL && name[0] != '\0' ? name : "?", text);
        return;
    }
    size_t len = strlen(text), pct = 0;
    for (const char *p = text; *p; p++)
        pct += *p == '%';
    if (pct == 0) {
        host->logger(host->componentEnvironment, name, status, category, text);
        return;
    }
    char *escaped = malloc(len + pct + 1);
    if (escaped == NULL) {
        host->logger(host->componentEnvironment, name, status, category, "%s", text);
        return;
    }
    char *o = escaped;
    for (const char *p = text; *p; p++) {
        *o++ = *p;
        if (*p == '%')
            *o++ = '%';
    }
    *o = '\0';
    host->logger(host->componentEnvironment, name, status, category, escaped);
    free(escaped);
}

/* The launcher's own line (a refusal), whatever the logging setting; text is freed. NULL text: memory ran
 * out while writing it. */
static fmi2Status report(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, char *text)
{
    send(host, name, status, category_of(status), text != NULL ? text : "out of memory (the message is lost)");
    free(text);
    return status;
}

#define REFUSE(inst, status, ...) report(&(inst)->host, (inst)->name, status, sarc_format(__VA_ARGS__))

/* A message of the slave, shown while debug logging is on and its category is asked for. */
static void slave_log(const Instance *inst, fmi2Status status, const char *category, const char *text)
{
    if (!inst->logging)
        return;
    int wanted = inst->ncategories == 0;
    for (size_t i = 0; i < inst->ncategories && !wanted; i++)
        wanted = strcmp(inst->categories[i], category) == 0;
    if (wanted)
        send(&inst->host, inst->name, status, category, text);
}

/* The str of o's attribute name as UTF-8 (borrowed from the object, kept in *keep), or NULL. */
static const char *text_attr(PyObject *o, const char *name, PyObject **keep)
{
    *keep = py.PyObject_GetAttrString(o, name);
    if (*keep == NULL || *keep == py.None)
        return NULL;
    Py_ssize_t n;
    return py.PyUnicode_AsUTF8AndSize(*keep, &n);
}

/* Forwards and empties the slave's log queue (with the GIL, no exception pending). */
static void drain(Instance *inst)
{
    if (inst->queue == NULL)
        return;
    Py_ssize_t n = py.PyList_Size(inst->queue);
    if (n <= 0) {
        if (n < 0)
            py.PyErr_Clear();
        return;
    }
    /* the slave queues every message whatever the setting: with logging off none is read, only dropped */
    for (Py_ssize_t i = 0; i < n && inst->logging; i++) {
        PyObject *msg = py.PyList_GetItem(inst->queue, i), *text_obj, *cat_obj;
        PyObject *status_obj = msg != NULL ? py.PyObject_GetAttrString(msg, "status") : NULL;
        long status = status_obj != NULL ? py.PyLong_AsLong(status_obj) : (long)fmi2Error;
        const char *text = msg != NULL ? text_attr(msg, "msg", &text_obj) : NULL;
        const char *category = msg != NULL ? text_attr(msg, "category", &cat_obj) : NULL;
        fmi2Status st = status >= fmi2OK && status <= fmi2Pending ? (fmi2Status)status : fmi2Error;
        slave_log(inst, st, category != NULL ? category : category_of(st),
                  text != NULL ? text : "(a log message that is not a str)");
        py.PyErr_Clear();
        if (status_obj != NULL)
            py.Py_DecRef(status_obj);
        if (msg != NULL) {
            if (text_obj != NULL)
                py.Py_DecRef(text_obj);
            if (cat_obj != NULL)
                py.Py_DecRef(cat_obj);
        }
    }
    if (py.PyList_SetSlice(inst->queue, 0, n, NULL) != 0)
        py.PyErr_Clear();
}

/* The pending Python exception as fmi2Fatal: the slave's queued messages first (its own account of the
 * refusal), then pythonfmu's line naming the method and the exception. */
static fmi2Status python_failure(Instance *inst, const char *what)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    py.PyErr_NormalizeException(&type, &value, &tb);
    drain(inst);
    PyObject *repr = value != NULL ? py.PyObject_Repr(value) : NULL;
    Py_ssize_t n;
    const char *text = repr != NULL ? py.PyUnicode_AsUTF8AndSize(repr, &n) : NULL;
    py.PyErr_Clear();
    char *line = sarc_format("Fatal py exception encountered: [%s] %s", what, text != NULL ? text : "unknown error");
    slave_log(inst, fmi2Fatal, "logStatusFatal", line != NULL ? line : "Fatal py exception encountered");
    free(line);
    PyObject *held[] = {repr, type, value, tb};
    for (size_t i = 0; i < 4; i++)
        if (held[i] != NULL)
            py.Py_DecRef(held[i]);
    return fmi2Fatal;
}

/* ---- the core ------------------------------------------------------------------------------------ */

/* The instance behind c, or NULL (and a line on stderr: there is no logger to use) when c is none. */
static Instance *instance(fmi2Component c, const char *function)
{
    Instance *inst = c;
    if (inst == NULL || inst->magic != INSTANCE_MAGIC) {
        fprintf(stderr, "[logStatusError] %s: %s component, not an instance made by fmi2Instantiate\n", function,
                inst == NULL ? "NULL" : "unknown");
        return NULL;
    }
    return inst;
}

/* An instance able to call Python: its slave exists (a failed fmi2Reset leaves none). */
static Instance *live(fmi2Component c, const char *function)
{
    Instance *inst = instance(c, function);
    if (inst != NULL && inst->slave == NULL) {
        REFUSE(inst, fmi2Error, "%s: the instance has no model (its fmi2Reset failed); only fmi2FreeInstance "
               "is possible", function);
        return NULL;
    }
    return inst;
}

/* returns fmi2Error from the calling function, after the line naming the argument */
/* inst when the pointer argument p (`what`) is given; NULL, after the refusal line, when p is NULL (or inst) */
static Instance *given(Instance *inst, const char *function, const void *p, const char *what)
{
    if (inst != NULL && p == NULL) {
        REFUSE(inst, fmi2Error, "%s: %s is NULL", function, what);
        return NULL;
    }
    return inst;
}

static void clear(PyObject **o)
{
    if (*o != NULL)
        py.Py_DecRef(*o);
    *o = NULL;
}

static void forget_slave(Instance *inst)
{
    for (size_t i = 0; i < M_COUNT; i++)
        clear(&inst->methods[i]);
    clear(&inst->strings);
    clear(&inst->queue);
    clear(&inst->slave);
}

/* The slave of the instance, and its log queue (pythonfmu's _get_log_queue is that attribute). */
static int adopt(Instance *inst, PyObject *slave)
{
    inst->slave = slave;
    inst->queue = py.PyObject_GetAttrString(slave, "log_queue");
    return inst->queue != NULL;
}

/* A new reference to the slave's method m (looked up once), or NULL with an exception set. */
static PyObject *method(Instance *inst, enum method m)
{
    if (inst->methods[m] == NULL)
        inst->methods[m] = py.PyObject_GetAttrString(inst->slave, METHOD[m]);
    if (inst->methods[m] != NULL)
        py.Py_IncRef(inst->methods[m]);
    return inst->methods[m];
}

/* slave.<m>(the argc arguments) with the GIL held: the result, or NULL with an exception set. The
 * arguments are new references, consumed; a NULL one (its creation failed) has set an exception. */
static PyObject *call(Instance *inst, enum method m, int argc, PyObject *a, PyObject *b, PyObject *c)
{
    PyObject *args[3] = {a, b, c}, *result = NULL;
    int ok = 1;
    for (int i = 0; i < argc; i++)
        ok = ok && args[i] != NULL;
    PyObject *f = ok ? method(inst, m) : NULL;
    if (f != NULL) {
        result = argc == 0 ? py.PyObject_CallFunctionObjArgs(f, NULL)
               : argc == 1 ? py.PyObject_CallFunctionObjArgs(f, a, NULL)
               : argc == 2 ? py.PyObject_CallFunctionObjArgs(f, a, b, NULL)
                           : py.PyObject_CallFunctionObjArgs(f, a, b, c, NULL);
        py.Py_DecRef(f);
    }
    for (int i = 0; i < argc; i++)
        if (args[i] != NULL)
            py.Py_DecRef(args[i]);
    return result;
}

/* The end of every call into the slave: its result checked, its messages forwarded, the GIL released. */
static fmi2Status finish(Instance *inst, PyGILState_STATE gil, PyObject *result, enum method m)
{
    fmi2Status st = fmi2OK;
    if (result == NULL)
        st = python_failure(inst, METHOD[m]);
    else {
        py.Py_DecRef(result);
        drain(inst);
    }
    py.PyGILState_Release(gil);
    return st;
}

static PyObject *none(void)
{
    py.Py_IncRef(py.None);
    return py.None;
}

fmi2Status sarc_no_argument(fmi2Component c, const char *function, enum method m)
{
    Instance *inst = live(c, function);
    if (inst == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    return finish(inst, gil, call(inst, m, 0, NULL, NULL, NULL), m);
}

fmi2Status sarc_setup(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_defined,
                        fmi2Real stop)
{
    Instance *inst = live(c, "fmi2SetupExperiment");
    if (inst == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *r = call(inst, M_SETUP, 3, py.PyFloat_FromDouble(t0), stop_defined ? py.PyFloat_FromDouble(stop) : none(),
                       tol_defined ? py.PyFloat_FromDouble(tol) : none());
    return finish(inst, gil, r, M_SETUP);
}

fmi2Status sarc_step(fmi2Component c, fmi2Real t, fmi2Real h)
{
    Instance *inst = live(c, "fmi2DoStep");
    if (inst == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *r = call(inst, M_STEP, 2, py.PyFloat_FromDouble(t), py.PyFloat_FromDouble(h), NULL);
    int ok = r != NULL ? py.PyObject_IsTrue(r) : -1;
    if (r != NULL && ok < 0) { /* a result without a truth value: its exception */
        py.Py_DecRef(r);
        r = NULL;
    }
    fmi2Status st = finish(inst, gil, r, M_STEP);
    if (st != fmi2OK)
        return st;
    inst->last_successful_time = ok ? t + h : t;
    if (!ok)
        inst->terminated = fmi2True;
    return ok ? fmi2OK : fmi2Discard;
}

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
    enum method m = (enum method)(M_SET_REAL + k);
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
    if (n == 0)
        return fmi2OK;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    enum method m = (enum method)(M_GET_REAL + k);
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

/* ---- FMU states ---------------------------------------------------------------------------------- */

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

/* ---- instantiation ------------------------------------------------------------------------------- */

static void free_instance(Instance *inst)
{
    for (size_t i = 0; i < inst->ncategories; i++)
        free(inst->categories[i]);
    free(inst->categories);
    inst->magic = 0;
    free(inst->name);
    free(inst);
}

/* What the slave is made from, in the folder: the script slavemodule.txt names (it must be readable), the
 * GUID the build recorded and the module of launch.py. 0 and *why when the folder is not this FMU's. */
static int read_resources(const char *folder, char **script, char **guid, char **launch, char **why)
{
    *script = sarc_read_line(folder, "slavemodule.txt");
    if (*script == NULL) {
        *why = sarc_format("the resources folder %s has no slavemodule.txt (it is not this FMU's resources, or the FMU "
                           "was not unzipped whole)", folder);
        return 0;
    }
    char *file = sarc_format("%s/%s.py", folder, *script);
    int readable = file != NULL && access(file, R_OK) == 0;
    free(file);
    if (!readable) {
        *why = sarc_format("the resources folder %s has no readable %s.py, the script slavemodule.txt names (the FMU "
                           "was not unzipped whole)", folder, *script);
        return 0;
    }
    const char *const files[] = {GUID_FILE, LAUNCH_FILE};
    char **into[] = {guid, launch};
    for (size_t i = 0; i < 2; i++) {
        *into[i] = sarc_read_line(folder, files[i]);
        if (*into[i] == NULL) {
            *why = sarc_format("the resources folder %s has no %s (written by the build): the FMU is incomplete or was "
                               "not built by fmubuild", folder, files[i]);
            return 0;
        }
    }
    return 1;
}

/* The folder at the front of sys.path (once), as pythonfmu puts it, so that the script imports. */
static int on_path(PyObject *folder)
{
    PyObject *path = py.PySys_GetObject("path"); /* borrowed */
    int has = path != NULL ? py.PySequence_Contains(path, folder) : -1;
    return has == 1 || (has == 0 && py.PyList_Insert(path, 0, folder) == 0);
}

/* The slave, made by launch.instantiate; NULL and *why (the cause and remedy) when there is none. With the
 * GIL. */
static PyObject *make_slave(Instance *inst, const char *launch, const char *script, char **why)
{
    PyObject *module = py.PyImport_ImportModule(launch);
    PyObject *f = module != NULL ? py.PyObject_GetAttrString(module, "instantiate") : NULL;
    PyObject *script_name = f != NULL ? py.PyUnicode_FromString(script) : NULL;
    PyObject *model_name = script_name != NULL ? py.PyUnicode_FromString(model) : NULL;
    PyObject *result = model_name != NULL ? py.PyObject_CallFunctionObjArgs(f, script_name, model_name, inst->kwargs, NULL)
                                          : NULL;
    if (script_name != NULL)
        py.Py_DecRef(script_name);
    if (model_name != NULL)
        py.Py_DecRef(model_name);
    PyObject *slave = NULL;
    if (result != NULL) {
        PyObject *made = py.PyTuple_GetItem(result, 0), *message = py.PyTuple_GetItem(result, 1);
        Py_ssize_t n;
        if (made != NULL && made != py.None) {
            py.Py_IncRef(made);
            slave = made;
        } else if (message != NULL) {
            const char *text = py.PyUnicode_AsUTF8AndSize(message, &n);
            *why = sarc_format("%s", text != NULL ? text : "launch.instantiate gave no reason");
        }
        py.Py_DecRef(result);
    }
    if (slave == NULL && *why == NULL) {
        PyObject *type = NULL, *value = NULL, *tb = NULL;
        py.PyErr_Fetch(&type, &value, &tb);
        py.PyErr_NormalizeException(&type, &value, &tb);
        PyObject *repr = value != NULL ? py.PyObject_Repr(value) : NULL;
        Py_ssize_t n;
        const char *text = repr != NULL ? py.PyUnicode_AsUTF8AndSize(repr, &n) : NULL;
        *why = sarc_format("its launch module %s does not run in this Python: %s. Remedy: check that the FMU was "
                           "unzipped whole and that the host runs Python 3.10 to 3.13", launch,
                           text != NULL ? text : "unknown error");
        PyObject *held[] = {repr, type, value, tb};
        for (size_t i = 0; i < 4; i++)
            if (held[i] != NULL)
                py.Py_DecRef(held[i]);
    }
    py.PyErr_Clear();
    if (f != NULL)
        py.Py_DecRef(f);
    if (module != NULL)
        py.Py_DecRef(module);
    return slave;
}

static PyObject *make_kwargs(const char *name, const char *folder, fmi2Boolean visible)
{
    PyObject *kwargs = py.PyDict_New();
    const char *const keys[] = {"instance_name", "resources", "visible"};
    PyObject *values[] = {py.PyUnicode_FromString(name), py.PyUnicode_DecodeFSDefault(folder),
                          py.PyLong_FromLong(visible)};
    for (size_t i = 0; i < 3; i++) {
        if (kwargs != NULL && (values[i] == NULL || py.PyDict_SetItemString(kwargs, keys[i], values[i]) != 0))
            clear(&kwargs);
        if (values[i] != NULL)
            py.Py_DecRef(values[i]);
    }
    return kwargs;
}

/* The instance, with its slave made; NULL and *why (allocated) when there is none. With the folder checked. */
static Instance *new_instance(const char *name, const char *folder, const char *script, const char *launch,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging,
                              char **why)
{
    Instance *inst = calloc(1, sizeof *inst);
    if (inst == NULL || (inst->name = strdup(name)) == NULL) {
        free(inst);
        *why = sarc_format("fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->magic = INSTANCE_MAGIC;
    if (functions != NULL)
        inst->host = *functions;
    inst->logging = logging != fmi2False;
    inst->last_successful_time = NAN; /* until a step succeeded, as pythonfmu */
    PyGILState_STATE gil = py.PyGILState_Ensure();
    PyObject *dir = py.PyUnicode_DecodeFSDefault(folder);
    inst->kwargs = make_kwargs(name, folder, visible);
    int ok = dir != NULL && inst->kwargs != NULL && on_path(dir);
    if (dir != NULL)
        py.Py_DecRef(dir);
    if (!ok) {
        py.PyErr_Clear();
        *why = sarc_format("fmi2Instantiate: the resources folder %s cannot be put on Python's path", folder);
    } else {
        char *cause = NULL;
        PyObject *slave = make_slave(inst, launch, script, &cause);
        if (slave == NULL || !adopt(inst, slave) || (inst->cls = py.PyObject_Type(slave)) == NULL) {
            py.PyErr_Clear();
            *why = sarc_format("%s FMU cannot be instantiated: %s", model, cause != NULL ? cause : "out of memory");
        } else
            drain(inst);
        free(cause);
    }
    if (*why != NULL) {
        forget_slave(inst);
        clear(&inst->cls);
        clear(&inst->kwargs);
    }
    py.PyGILState_Release(gil);
    if (*why != NULL) {
        free_instance(inst);
        return NULL;
    }
    return inst;
}

fmi2Component sarc_instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String location,
                                 const fmi2CallbackFunctions *functions, fmi2Boolean visible, fmi2Boolean logging)
{
    /* a refusal is NULL and one line to the host's logger, or to stderr when it gives none */
    char *why = NULL, *script = NULL, *recorded = NULL, *launch = NULL, *folder = NULL;
    Instance *inst = NULL;
    if (name == NULL || name[0] == '\0')
        why = sarc_format("fmi2Instantiate: instanceName is NULL or empty; FMI 2.0 requires a non-empty name for the "
                          "instance");
    else if (sarc_utf8_error(name) >= 0)
        why = sarc_format("fmi2Instantiate: instanceName is not valid UTF-8 (byte offset %ld); FMI 2.0 strings are "
                          "UTF-8", sarc_utf8_error(name));
    else if (type != fmi2CoSimulation)
        why = sarc_format("fmi2Instantiate: fmuType = %d (%s) is not provided: this FMU implements Co-Simulation only "
                          "(fmuType = fmi2CoSimulation = %d)", (int)type,
                          type == fmi2ModelExchange ? "fmi2ModelExchange" : "no fmi2Type", (int)fmi2CoSimulation);
    else if ((folder = sarc_resource_folder(location, &why)) == NULL ||
             !read_resources(folder, &script, &recorded, &launch, &why)) {
        char *line = sarc_format("fmi2Instantiate: %s", why != NULL ? why : "out of memory");
        free(why);
        why = line;
    } else if (guid == NULL || strcmp(guid, recorded) != 0)
        why = sarc_format("fmi2Instantiate: fmuGUID %s%s%s does not match this FMU's GUID %s: the model description "
                          "the host read belongs to another build of the FMU (or to another FMU)", guid ? "'" : "",
                          guid ? guid : "is NULL and", guid ? "'" : "", recorded);
    else if (pthread_once(&start_once, start), !started)
        why = sarc_format("fmi2Instantiate: %s", start_error != NULL ? start_error : "out of memory");
    else
        inst = new_instance(name, folder, script, launch, functions, visible, logging, &why);
    free(folder), free(script), free(recorded), free(launch);
    if (inst == NULL)
        report(functions, name, fmi2Fatal, why);
    return inst;
}

void sarc_free_instance(fmi2Component c)
{
    Instance *inst = c != NULL ? instance(c, "fmi2FreeInstance") : NULL; /* NULL: allowed, nothing to do */
    if (inst == NULL)
        return;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    drain(inst);
    forget_slave(inst);
    clear(&inst->cls);
    clear(&inst->kwargs);
    py.PyGILState_Release(gil);
    free_instance(inst);
}

fmi2Status sarc_reset(fmi2Component c)
{
    Instance *inst = instance(c, "fmi2Reset");
    if (inst == NULL)
        return fmi2Error;
    PyGILState_STATE gil = py.PyGILState_Ensure();
    drain(inst);
    forget_slave(inst);
    PyObject *args = py.PyTuple_New(0);
    PyObject *slave = args != NULL ? py.PyObject_Call(inst->cls, args, inst->kwargs) : NULL;
    if (args != NULL)
        py.Py_DecRef(args);
    if (slave == NULL || !adopt(inst, slave)) {
        fmi2Status st = python_failure(inst, "initialize");
        forget_slave(inst);
        py.PyGILState_Release(gil);
        return st;
    }
    drain(inst);
    py.PyGILState_Release(gil);
    return fmi2OK;
}

fmi2Status sarc_debug_logging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[])
{
    Instance *inst = instance(c, "fmi2SetDebugLogging");
    if (inst == NULL)
        return fmi2Error;
    if (n > 0 && categories == NULL)
        return REFUSE(inst, fmi2Error, "fmi2SetDebugLogging: the categories array is NULL with nCategories = %zu", n);
    for (size_t i = 0; i < n; i++)
        if (categories[i] == NULL)
            return REFUSE(inst, fmi2Error, "fmi2SetDebugLogging: categories[%zu] is NULL; give the name of a log "
                          "category of the model description", i);
    char **copy = n > 0 ? calloc(n, sizeof *copy) : NULL;
    for (size_t i = 0; copy != NULL && i < n; i++)
        if ((copy[i] = strdup(categories[i])) == NULL) {
            while (i > 0)
                free(copy[--i]);
            free(copy);
            copy = NULL;
        }
    if (n > 0 && copy == NULL)
        return REFUSE(inst, fmi2Error, "fmi2SetDebugLogging: out of memory for %zu categories", n);
    for (size_t i = 0; i < inst->ncategories; i++)
        free(inst->categories[i]);
    free(inst->categories);
    inst->ncategories = n;
    inst->categories = copy;
    inst->logging = on != fmi2False;
    return fmi2OK;
}

/* What pythonfmu does not provide: the same statuses and messages (shown while debug logging is on). */
fmi2Status sarc_unsupported(fmi2Component c, const char *function, fmi2Status status, const char *text, const void *out)
{
    Instance *inst = given(instance(c, function), function, out, "the value pointer");
    if (inst == NULL)
        return fmi2Error;
    slave_log(inst, status, category_of(status), text);
    return status;
}

fmi2Status sarc_real_status(fmi2Component c, fmi2StatusKind kind, fmi2Real *value)
{
    Instance *inst = given(instance(c, "fmi2GetRealStatus"), "fmi2GetRealStatus", value, "the value pointer");
    if (inst == NULL)
        return fmi2Error;
    if (kind != fmi2LastSuccessfulTime)
        return sarc_unsupported(c, "fmi2GetRealStatus", fmi2Discard, "Invalid status inquiry for fmi2GetRealStatus", value);
    *value = inst->last_successful_time;
    return fmi2OK;
}

fmi2Status sarc_boolean_status(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *value)
{
    Instance *inst = given(instance(c, "fmi2GetBooleanStatus"), "fmi2GetBooleanStatus", value, "the value pointer");
    if (inst == NULL)
        return fmi2Error;
    if (kind != fmi2Terminated)
        return sarc_unsupported(c, "fmi2GetBooleanStatus", fmi2Discard, "FMI function not supported: fmi2GetBooleanStatus",
                           value);
    *value = inst->terminated;
    return fmi2OK;
}
