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
 * _fmu_state_from_bytes; fmi2Reset constructs the class again. A slave that has a port_block() method
 * (ours, fmus/fmi/ports.py) shares its Real ports in a bytearray, from which fmi2SetReal of inputs and
 * fmi2GetReal of ports are served in C while its flags allow (ports.h); a slave without one gets every call. The messages the slave queues on its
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
 * This file holds the core's instances, their messages and their life cycle; values.c its get and set
 * calls, states.c its FMU states (core.h is what they share). The entry points of fmi2.c call it, one
 * line each (launcher.h). A call that reaches the slave takes the GIL (PyGILState_Ensure) for its duration,
 * so any thread may call, and instances of several FMUs share one interpreter; one served from the port
 * block takes none.
 */
#define _GNU_SOURCE 1
#include "core.h"
#include "text.h"

#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

const char *const METHOD[M_COUNT] = {
    "setup_experiment", "enter_initialization_mode", "exit_initialization_mode", "terminate", "do_step",
    "_get_fmu_state", "_set_fmu_state", "get_real", "get_integer", "get_boolean", "get_string", "set_real",
    "set_integer", "set_boolean", "set_string"};

#define INSTANCE_MAGIC 0x53415243u /* "SARC": tells our instances from NULL, freed or foreign pointers */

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
    if (strchr(text, '%') == NULL) {
        host->logger(host->componentEnvironment, name, status, category, text);
        return;
    }
    char *escaped = sarc_escape_percent(text);
    if (escaped == NULL) {
        host->logger(host->componentEnvironment, name, status, category, "%s", text);
        return;
    }
    host->logger(host->componentEnvironment, name, status, category, escaped);
    free(escaped);
}

fmi2Status report(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, char *text)
{
    send(host, name, status, category_of(status), text != NULL ? text : "out of memory (the message is lost)");
    free(text);
    return status;
}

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

void drain(Instance *inst)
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

/* The repr of the pending Python exception (allocated; NULL when memory ran out), which is cleared. */
static char *exception_text(void)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb);
    py.PyErr_NormalizeException(&type, &value, &tb);
    PyObject *repr = value != NULL ? py.PyObject_Repr(value) : NULL;
    Py_ssize_t n;
    const char *text = repr != NULL ? py.PyUnicode_AsUTF8AndSize(repr, &n) : NULL;
    char *copy = sarc_format("%s", text != NULL ? text : "unknown error");
    py.PyErr_Clear();
    PyObject *held[] = {repr, type, value, tb};
    for (size_t i = 0; i < 4; i++)
        if (held[i] != NULL)
            py.Py_DecRef(held[i]);
    return copy;
}

/* The pending Python exception as fmi2Fatal: the slave's queued messages first (its own account of the
 * refusal), then pythonfmu's line naming the method and the exception. */
static fmi2Status python_failure(Instance *inst, const char *what)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    py.PyErr_Fetch(&type, &value, &tb); /* drain runs Python: the exception waits */
    drain(inst);
    py.PyErr_Restore(type, value, tb);
    char *text = exception_text();
    char *line = sarc_format("Fatal py exception encountered: [%s] %s", what, text != NULL ? text : "unknown error");
    slave_log(inst, fmi2Fatal, "logStatusFatal", line != NULL ? line : "Fatal py exception encountered");
    free(line);
    free(text);
    return fmi2Fatal;
}

/* ---- the core ------------------------------------------------------------------------------------ */

Instance *instance(fmi2Component c, const char *function)
{
    Instance *inst = c;
    if (inst == NULL || inst->magic != INSTANCE_MAGIC) {
        fprintf(stderr, "[logStatusError] %s: %s component, not an instance made by fmi2Instantiate\n", function,
                inst == NULL ? "NULL" : "unknown");
        return NULL;
    }
    return inst;
}

Instance *live(fmi2Component c, const char *function)
{
    Instance *inst = instance(c, function);
    if (inst != NULL && inst->slave == NULL) {
        REFUSE(inst, fmi2Error, "%s: the instance has no model (its fmi2Reset failed); only fmi2FreeInstance "
               "is possible", function);
        return NULL;
    }
    return inst;
}

Instance *given(Instance *inst, const char *function, const void *p, const char *what)
{
    if (inst != NULL && p == NULL) {
        REFUSE(inst, fmi2Error, "%s: %s is NULL", function, what);
        return NULL;
    }
    return inst;
}

void clear(PyObject **o)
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
    clear(&inst->port_owner);
    sarc_ports_open(&inst->ports, NULL, 0);
    clear(&inst->slave);
}

/* The slave of the instance, its log queue (pythonfmu's _get_log_queue is that attribute) and, when it
 * shares them (a port_block method, fmus/fmi/ports.py), its ports. 0 with an exception set when it cannot
 * be used. */
static int adopt(Instance *inst, PyObject *slave)
{
    inst->slave = slave;
    inst->queue = py.PyObject_GetAttrString(slave, "log_queue");
    if (inst->queue == NULL)
        return 0;
    PyObject *f = py.PyObject_GetAttrString(slave, "port_block");
    if (f == NULL) { /* a slave that shares no ports: every call goes to it */
        py.PyErr_Clear();
        return 1;
    }
    PyObject *block = py.PyObject_CallFunctionObjArgs(f, NULL);
    py.Py_DecRef(f);
    if (block == NULL)
        return 0;
    PyObject *type = py.PyObject_Type(block);
    int bytearray = type != NULL && type == py.ByteArrayType;
    char *bytes = bytearray ? py.PyByteArray_AsString(block) : NULL;
    Py_ssize_t size = bytes != NULL ? py.PyByteArray_Size(block) : -1;
    if (type != NULL)
        py.Py_DecRef(type);
    if (size < 0 || !sarc_ports_open(&inst->ports, (unsigned char *)bytes, (size_t)size)) {
        py.Py_DecRef(block);
        if (py.PyErr_Occurred() == NULL)
            py.PyErr_SetString(*py.RuntimeError, "the slave's port_block() is not a port block of this launcher "
                               "(fmus.fmi.ports and the launcher's ports.h disagree)");
        return 0;
    }
    inst->port_owner = block; /* its bytes stay where they are while it is held */
    return 1;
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

PyObject *call(Instance *inst, enum method m, int argc, PyObject *a, PyObject *b, PyObject *c)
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

fmi2Status finish(Instance *inst, PyGILState_STATE gil, PyObject *result, enum method m)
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
        char *text = exception_text();
        *why = sarc_format("its launch module %s does not run in this Python: %s. Remedy: check that the FMU was "
                           "unzipped whole and that the host runs Python 3.10 to 3.13", launch,
                           text != NULL ? text : "unknown error");
        free(text);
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
        int usable = slave != NULL && adopt(inst, slave) && (inst->cls = py.PyObject_Type(slave)) != NULL;
        if (slave != NULL && !usable)
            cause = exception_text();
        if (!usable)
            *why = sarc_format("%s FMU cannot be instantiated: %s", model, cause != NULL ? cause : "out of memory");
        else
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
             !sarc_read_resources(folder, GUID_FILE, LAUNCH_FILE, &script, &recorded, &launch, &why)) {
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
