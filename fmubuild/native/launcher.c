/*
 * Native launcher for pythonfmu FMUs: lets non-Python FMI hosts (FMI Library based tools, OSP libcosim,
 * plain C programs) load a pythonfmu 0.7.0 FMU.
 *
 * Why it is needed: pythonfmu's binary does not link libpython (it expects to live inside a Python
 * process). A C host gets "undefined symbol: _Py_NoneStruct"; adding libpython as a needed library is
 * not enough either, because a host that dlopen()s the FMU with RTLD_LOCAL keeps Python's symbols out of
 * the global scope, and Python's own extension modules (math, _random, ...) then fail to load.
 *
 * What it does: it is installed as binaries/linux64/<modelIdentifier>.so; the original pythonfmu binary
 * sits beside it as <modelIdentifier>_pythonfmu.so. On the first fmi2Instantiate it
 *   1. reuses a Python already in the process (fmpy and other Python hosts: Py_IsInitialized is found in
 *      the global scope), else dlopen()s libpython with RTLD_GLOBAL, so extension modules resolve: the
 *      runtime the FMU carries in binaries/linux64/python/ (found from this file's own path, dladdr),
 *      unless $SARC_FMU_LIBPYTHON names another;
 *   2. initializes the interpreter if nobody has (isolated config: the host's environment variables and
 *      signal handlers are left alone; on the bundled runtime exactly its zipped standard library and
 *      lib-dynload are on the module path, no site);
 *   3. releases the GIL (pythonfmu takes it per call with PyGILState_Ensure, from any thread);
 *   4. dlopen()s the pythonfmu binary RTLD_LOCAL and forwards every FMI 2.0 co-simulation function to it.
 * Python is never finalized nor unloaded: extension modules cannot be unloaded safely, and several FMUs
 * share one interpreter.
 *
 * When the FMU cannot run, fmi2Instantiate returns NULL and one line naming the cause and the remedy goes
 * to the host's logger (status fmi2Fatal, category logStatusFatal) whatever the logging setting: a
 * missing libpython is found here; when pythonfmu's own fmi2Instantiate fails (an import error, a Python
 * outside the supported versions), its message reaches the host only with debug logging on, so the
 * launcher loads the FMU's script once more itself to name the exception (diagnose()).
 *
 * Where libpython is looked for, first hit wins: $SARC_FMU_LIBPYTHON; the bundled runtime; for FMUs built
 * without one, the path recorded at build time (SARC_LIBPYTHON) and the sonames SARC_LIBPYTHON_SONAME and
 * libpython3.X.so through the loader's search (with the build venv's python as program name).
 * Every Python call goes through dlsym() so this library has no undefined Python symbols (it is linked
 * with -z defs); Python.h is used only for types, which fixes the interpreter's minor version.
 */
#define _GNU_SOURCE 1
#include <Python.h>
#include <dlfcn.h>
#include <libgen.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2/fmi2Functions.h"

/* Paths and messages are cut at their buffers' size, on purpose: a cut message is still one line. */
#pragma GCC diagnostic ignored "-Wformat-truncation"

#ifndef SARC_LIBPYTHON
#define SARC_LIBPYTHON ""
#endif
#ifndef SARC_LIBPYTHON_SONAME
#define SARC_LIBPYTHON_SONAME ""
#endif
#ifndef SARC_PYTHON_EXE
#define SARC_PYTHON_EXE ""
#endif
#ifndef SARC_PYTHON_HOME
#define SARC_PYTHON_HOME ""
#endif

#define STR_(x) #x
#define STR(x) STR_(x)
#define PYLIB_GENERIC "libpython" STR(PY_MAJOR_VERSION) "." STR(PY_MINOR_VERSION) ".so"

/* The inner binary's entry points; filled once by load_inner(). */
#define FMI2_CS_FUNCTIONS(X)                                                                        \
    X(SetDebugLogging) X(Instantiate) X(FreeInstance) X(SetupExperiment)                            \
    X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset) X(GetReal)           \
    X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) X(SetInteger) X(SetBoolean) X(SetString)    \
    X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize) X(SerializeFMUstate)    \
    X(DeSerializeFMUstate) X(GetDirectionalDerivative) X(SetRealInputDerivatives)                   \
    X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus) X(GetRealStatus)               \
    X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

static struct {
#define X(name) fmi2##name##TYPE *name;
    FMI2_CS_FUNCTIONS(X)
#undef X
} inner;

/* pythonfmu's finalizePythonInterpreter(), which empties its static std::shared_ptr<PyState>. */
static void (*inner_finalize)(void);

/* where Python's functions are looked up: RTLD_DEFAULT in a Python host, else the libpython loaded here */
static void *pylib;

static pthread_once_t load_once = PTHREAD_ONCE_INIT;
static int loaded;          /* 1 once every entry point is resolved */
static char load_error[2048];

static void fail(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(load_error, sizeof load_error, fmt, ap);
    va_end(ap);
}

/* Python in the global scope, or NULL: found when the host is a Python process (executable linked to
 * libpython or exporting its symbols), or when a previous launcher loaded libpython RTLD_GLOBAL. */
static void *global_python(void)
{
    return dlsym(RTLD_DEFAULT, "Py_IsInitialized");
}

#define PYVER STR(PY_MAJOR_VERSION) "." STR(PY_MINOR_VERSION)
#define PYVER_NODOT STR(PY_MAJOR_VERSION) STR(PY_MINOR_VERSION)

/* The runtime the FMU carries beside the launcher (fmubuild/runtime.py):
 * <dir>/python/lib/{libpython3.X.so.1.0, python3X.zip, python3.X/lib-dynload/} and the libraries that
 * libpython and its extension modules link (fmubuild.runtime.BUNDLED_LIBS), loaded first by absolute
 * path so that their sonames resolve */
static const char *const BUNDLED_LIBS[] = {"libexpat.so.1", "libffi.so.8"};
static char rt_home[4096], rt_lib[4200], rt_zip[4200], rt_dynload[4200];

static void locate_runtime(const char *launcher_path)
{
    char dir[4096];
    snprintf(dir, sizeof dir, "%s", launcher_path);
    char *slash = strrchr(dir, '/');
    if (slash == NULL)
        return;
    *slash = '\0';
    snprintf(rt_home, sizeof rt_home, "%s/python", dir);
    snprintf(rt_lib, sizeof rt_lib, "%s/lib/libpython" PYVER ".so.1.0", rt_home);
    snprintf(rt_zip, sizeof rt_zip, "%s/lib/python" PYVER_NODOT ".zip", rt_home);
    snprintf(rt_dynload, sizeof rt_dynload, "%s/lib/python" PYVER "/lib-dynload", rt_home);
}

/* libpython, first hit wins: $SARC_FMU_LIBPYTHON (an override), the bundled runtime, then what the build
 * recorded (FMUs built without a runtime). *bundled says whether the bundled one was loaded. */
static void *open_libpython(char *tried, size_t n, int *bundled)
{
    const char *candidates[] = {getenv("SARC_FMU_LIBPYTHON"), rt_lib, SARC_LIBPYTHON, SARC_LIBPYTHON_SONAME,
                                PYLIB_GENERIC};
    tried[0] = '\0';
    for (size_t i = 0; i < sizeof candidates / sizeof *candidates; i++) {
        const char *c = candidates[i];
        if (c == NULL || c[0] == '\0')
            continue;
        if (c == rt_lib) {
            if (access(rt_lib, F_OK) != 0)
                continue;
            int missing = 0;
            for (size_t j = 0; j < sizeof BUNDLED_LIBS / sizeof *BUNDLED_LIBS && !missing; j++) {
                char dep[4300];
                snprintf(dep, sizeof dep, "%s/lib/%s", rt_home, BUNDLED_LIBS[j]);
                if (dlopen(dep, RTLD_NOW | RTLD_GLOBAL) == NULL) {
                    size_t used = strlen(tried);
                    snprintf(tried + used, n - used, "%s%s (%s)", used ? "; " : "", dep, dlerror());
                    missing = 1;
                }
            }
            if (missing)
                continue;
        }
        /* RTLD_GLOBAL also promotes a libpython the host already loaded RTLD_LOCAL. */
        void *h = dlopen(c, RTLD_NOW | RTLD_GLOBAL);
        if (h != NULL) {
            *bundled = c == rt_lib;
            return h;
        }
        size_t used = strlen(tried);
        snprintf(tried + used, n - used, "%s%s (%s)", used ? "; " : "", c, dlerror());
    }
    return NULL;
}

#define PYSYM(lib, var, name)                                                                       \
    __typeof__(&name) var = (__typeof__(&name))dlsym(lib, #name);                                   \
    if (var == NULL) {                                                                              \
        fail("libpython lacks %s", #name);                                                          \
        return 0;                                                                                   \
    }

static int path_exists(const char *p) { return p[0] != '\0' && access(p, F_OK) == 0; }

/* Isolated start-up on the bundled runtime: exactly its zip and lib-dynload on the module path, no site,
 * the host's signal handlers and working directory left alone. */
static int configure_bundled(void *lib, PyConfig *config, PyStatus *st)
{
    PYSYM(lib, set_string, PyConfig_SetBytesString);
    PYSYM(lib, status_exception, PyStatus_Exception);
    PYSYM(lib, list_append, PyWideStringList_Append);
    PYSYM(lib, decode, Py_DecodeLocale);
    PYSYM(lib, raw_free, PyMem_RawFree);
    config->site_import = 0;
    config->install_signal_handlers = 0;
    config->write_bytecode = 0;
    config->pathconfig_warnings = 0;
    config->module_search_paths_set = 1;
    *st = set_string(config, &config->home, rt_home);
    /* an absolute executable inside the runtime (it need not exist): nothing is probed relative to the
     * host's working directory */
    char exe[4300];
    snprintf(exe, sizeof exe, "%s/bin/python" PYVER, rt_home);
    if (!status_exception(*st))
        *st = set_string(config, &config->executable, exe);
    if (!status_exception(*st))
        *st = set_string(config, &config->program_name, exe);
    const char *paths[] = {rt_zip, rt_dynload};
    for (size_t i = 0; i < 2 && !status_exception(*st); i++) {
        wchar_t *w = decode(paths[i], NULL);
        if (w == NULL) {
            fail("cannot decode the path %s", paths[i]);
            return 0;
        }
        *st = list_append(&config->module_search_paths, w);
        raw_free(w);
    }
    return 1;
}

static int ensure_python(void)
{
    void *lib = RTLD_DEFAULT;
    int bundled = 0;
    if (global_python() == NULL) {
        char tried[1536];
        lib = open_libpython(tried, sizeof tried, &bundled);
        if (lib == NULL) {
            fail("no usable Python runtime; tried: %s. Remedy: the FMU's bundled runtime needs Linux "
                 "x86-64 with glibc >= 2.35, libstdc++ (GCC >= 12) and libz; or load the FMU from a "
                 "Python 3.10-3.13 host (fmpy), or set SARC_FMU_LIBPYTHON to a shared libpython %d.%d.",
                 tried, PY_MAJOR_VERSION, PY_MINOR_VERSION);
            return 0;
        }
    }
    pylib = lib;
    PYSYM(lib, is_initialized, Py_IsInitialized);
    if (is_initialized())
        return 1;

    PYSYM(lib, init_isolated, PyConfig_InitIsolatedConfig);
    PYSYM(lib, set_string, PyConfig_SetBytesString);
    PYSYM(lib, init_from_config, Py_InitializeFromConfig);
    PYSYM(lib, config_clear, PyConfig_Clear);
    PYSYM(lib, status_exception, PyStatus_Exception);
    PYSYM(lib, save_thread, PyEval_SaveThread);

    PyConfig config;
    init_isolated(&config);
    PyStatus st = {0};
    if (bundled) {
        if (!configure_bundled(lib, &config, &st))
            return 0;
    } else if (path_exists(SARC_PYTHON_EXE))
        st = set_string(&config, &config.program_name, SARC_PYTHON_EXE);
    else if (path_exists(SARC_PYTHON_HOME))
        st = set_string(&config, &config.home, SARC_PYTHON_HOME);
    if (!status_exception(st))
        st = init_from_config(&config);
    config_clear(&config);
    if (status_exception(st)) {
        fail("Python initialization failed: %s%s%s", st.func ? st.func : "", st.func ? ": " : "",
             st.err_msg ? st.err_msg : "(no message)");
        return 0;
    }
    /* Leave the GIL free: pythonfmu acquires it per call. The main thread state is kept forever. */
    save_thread();
    return 1;
}

static void release_inner_state(void) { inner_finalize(); }

static void load_inner(void)
{
    Dl_info self;
    if (dladdr((void *)&load_inner, &self) == 0 || self.dli_fname == NULL) {
        fail("dladdr cannot locate the launcher library");
        return;
    }
    /* <dir>/<modelIdentifier>.so -> <dir>/<modelIdentifier>_pythonfmu.so */
    char path[4096];
    size_t len = strlen(self.dli_fname);
    if (len < 3 || strcmp(self.dli_fname + len - 3, ".so") != 0 || len + 16 > sizeof path) {
        fail("unexpected launcher file name %s", self.dli_fname);
        return;
    }
    memcpy(path, self.dli_fname, len - 3);
    strcpy(path + len - 3, "_pythonfmu.so");

    char real[4096];
    locate_runtime(realpath(self.dli_fname, real) != NULL ? real : self.dli_fname);
    if (!ensure_python())
        return;
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (h == NULL) {
        fail("cannot load %s: %s", path, dlerror());
        return;
    }
#define X(name)                                                                                     \
    inner.name = (fmi2##name##TYPE *)dlsym(h, "fmi2" #name);                                        \
    if (inner.name == NULL) {                                                                       \
        fail("%s does not export fmi2" #name, path);                                                \
        return;                                                                                     \
    }
    FMI2_CS_FUNCTIONS(X)
#undef X
    /* pythonfmu 0.7.0 destroys its static std::shared_ptr<PyState> twice when its library goes away
     * (exit, or dlclose): first its C++ static destructor (an exit handler registered when the library
     * was loaded) frees the control block, then its ELF destructor onLibraryUnload() assigns nullptr to
     * the destroyed pointer, which decrements -- and may free again -- that freed block (valgrind:
     * "invalid read in finalizePythonInterpreter, inside a block free'd by __run_exit_handlers"; when the
     * block went to an unsorted bin, the decrement hits its list pointer: "corrupted double-linked
     * list"). Exit handlers run in reverse order of registration, so one registered now runs before
     * that static destructor: it empties the pointer through pythonfmu's own function, and both later
     * destructions then find an empty pointer. */
    inner_finalize = (void (*)(void))dlsym(h, "finalizePythonInterpreter");
    if (inner_finalize != NULL && atexit(release_inner_state) != 0) {
        fail("cannot register the exit handler of %s", path);
        return;
    }
    loaded = 1;
}


/* Python code run by diagnose(): it reproduces what pythonfmu's fmi2Instantiate does (put resources/ on
 * sys.path, import the script named in slavemodule.txt, instantiate the model's class) and leaves in
 * `message` the cause and the remedy, or None when the FMU loads after all. */
static const char DIAGNOSIS[] =
    "import os, sys\n"
    "def _diagnose():\n"
    "    supported = (3, 10) <= sys.version_info[:2] <= (3, 13)\n"
    "    here = 'Python %d.%d (%s)' % (sys.version_info[0], sys.version_info[1], sys.executable or sys.prefix)\n"
    "    if not supported:\n"
    "        return ('this FMU runs on CPython 3.10 to 3.13; the host runs ' + here +\n"
    "                '. Remedy: load it from a host running Python 3.10 to 3.13.')\n"
    "    try:\n"
    "        import importlib\n"
    "        from urllib.parse import unquote, urlparse\n"
    "        folder = unquote(urlparse(uri).path) if uri.startswith('file:') else uri\n"
    "        with open(os.path.join(folder, 'slavemodule.txt'), encoding='utf-8') as f:\n"
    "            script = f.read().strip()\n"
    "        sys.path.insert(0, folder)\n"
    "        try:\n"
    "            getattr(importlib.import_module(script), model)(instance_name='diagnosis', resources=folder)\n"
    "        finally:\n"
    "            sys.path.remove(folder)\n"
    "    except BaseException as exc:\n"
    "        cause = '%s: %s' % (type(exc).__name__, exc)\n"
    "        if isinstance(exc, ImportError):\n"
    "            remedy = ('the module is part of the FMU or of the standard library: check that the FMU '\n"
    "                      'was unzipped whole and that ' + here + ' has its standard library')\n"
    "        else:\n"
    "            remedy = 'check the FMU\\'s parameters and resources, or report this line with the FMU'\n"
    "        return 'the FMU\\'s Python code does not load in ' + here + ': ' + cause + '. Remedy: ' + remedy + '.'\n"
    "    return None\n"
    "message = _diagnose()\n";

#define DIAGSYM(var, name)                                                                          \
    __typeof__(&name) var = (__typeof__(&name))dlsym(pylib, #name);                                 \
    if (var == NULL)                                                                                \
        return 0;

/* The cause of a failed inner fmi2Instantiate, into out; 0 when Python gives none. Takes the GIL. */
static int diagnose(const char *uri, const char *model, char *out, size_t n)
{
    DIAGSYM(gil_ensure, PyGILState_Ensure);
    DIAGSYM(gil_release, PyGILState_Release);
    DIAGSYM(dict_new, PyDict_New);
    DIAGSYM(dict_set, PyDict_SetItemString);
    DIAGSYM(dict_get, PyDict_GetItemString);
    DIAGSYM(builtins, PyEval_GetBuiltins);
    DIAGSYM(from_string, PyUnicode_FromString);
    DIAGSYM(as_utf8, PyUnicode_AsUTF8);
    DIAGSYM(run, PyRun_StringFlags);
    DIAGSYM(err_clear, PyErr_Clear);
    DIAGSYM(decref, Py_DecRef);

    int found = 0;
    PyGILState_STATE gil = gil_ensure();
    PyObject *ns = dict_new();
    PyObject *u = from_string(uri ? uri : ""), *m = from_string(model);
    if (ns != NULL && u != NULL && m != NULL && dict_set(ns, "__builtins__", builtins()) == 0 &&
        dict_set(ns, "uri", u) == 0 && dict_set(ns, "model", m) == 0) {
        PyObject *r = run(DIAGNOSIS, Py_file_input, ns, ns, NULL);
        PyObject *msg = r != NULL ? dict_get(ns, "message") : NULL; /* borrowed */
        const char *text = msg != NULL ? as_utf8(msg) : NULL;        /* NULL for None */
        if (text != NULL) {
            snprintf(out, n, "%s", text);
            found = 1;
        }
        if (r != NULL)
            decref(r);
    }
    err_clear();
    if (u != NULL)
        decref(u);
    if (m != NULL)
        decref(m);
    if (ns != NULL)
        decref(ns);
    gil_release(gil);
    return found;
}

/* The model identifier: the launcher's file name without its directory and ".so". */
static void model_identifier(char *out, size_t n)
{
    Dl_info self;
    out[0] = '\0';
    if (dladdr((void *)&model_identifier, &self) == 0 || self.dli_fname == NULL)
        return;
    const char *base = strrchr(self.dli_fname, '/');
    base = base ? base + 1 : self.dli_fname;
    size_t len = strlen(base);
    if (len > 3 && strcmp(base + len - 3, ".so") == 0)
        len -= 3;
    snprintf(out, n, "%.*s", (int)(len < n ? len : n - 1), base);
}

static void log_fatal(const fmi2CallbackFunctions *functions, fmi2String instanceName, const char *message)
{
    if (functions != NULL && functions->logger != NULL)
        functions->logger(functions->componentEnvironment, instanceName, fmi2Fatal, "logStatusFatal",
                          "%s", message);
    else
        fprintf(stderr, "%s (%s)\n", message, instanceName ? instanceName : "?");
}

/* ---- FMI 2.0 entry points ---------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    char line[4096];
    pthread_once(&load_once, load_inner);
    if (!loaded) {
        snprintf(line, sizeof line, "pythonfmu launcher: %s", load_error);
        log_fatal(functions, instanceName, line);
        return NULL;
    }
    fmi2Component c = inner.Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions,
                                        visible, loggingOn);
    if (c == NULL) {
        char model[256], cause[3072];
        model_identifier(model, sizeof model);
        if (!diagnose(fmuResourceLocation, model, cause, sizeof cause))
            snprintf(cause, sizeof cause, "pythonfmu gave no cause (run with debug logging on to see "
                     "its messages). Remedy: check the FMU's resources and the host's Python (3.10 to 3.13)");
        snprintf(line, sizeof line, "%s FMU cannot be instantiated: %s", model, cause);
        log_fatal(functions, instanceName, line);
    }
    return c;
}

/* Every other function needs a component, hence a successful fmi2Instantiate: no load check. */
#define FORWARD(name, params, args)                                                                 \
    fmi2Status fmi2##name params { return inner.name args; }

void fmi2FreeInstance(fmi2Component c)
{
    if (loaded && c != NULL)
        inner.FreeInstance(c);
}

FORWARD(SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]),
        (c, on, n, cat))
FORWARD(SetupExperiment,
        (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef,
         fmi2Real tStop),
        (c, tolDef, tol, t0, stopDef, tStop))
FORWARD(EnterInitializationMode, (fmi2Component c), (c))
FORWARD(ExitInitializationMode, (fmi2Component c), (c))
FORWARD(Terminate, (fmi2Component c), (c))
FORWARD(Reset, (fmi2Component c), (c))
FORWARD(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
        (c, vr, n, v))
FORWARD(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
        (c, vr, n, v))
FORWARD(SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
        (c, vr, n, v))
FORWARD(SetInteger,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
        (c, vr, n, v))
FORWARD(SetBoolean,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
        (c, vr, n, v))
FORWARD(SetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]),
        (c, vr, n, v))
FORWARD(GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD(FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD(SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size),
        (c, s, b, size))
FORWARD(DeSerializeFMUstate, (fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s),
        (c, b, size, s))
FORWARD(GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vu[], size_t nu, const fmi2ValueReference vk[],
         size_t nk, const fmi2Real dvk[], fmi2Real dvu[]),
        (c, vu, nu, vk, nk, dvk, dvu))
FORWARD(SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         const fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD(GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         fmi2Real v[]),
        (c, vr, n, order, v))
FORWARD(DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (c, t, h, noSetPrior))
FORWARD(CancelStep, (fmi2Component c), (c))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (c, k, v))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (c, k, v))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (c, k, v))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (c, k, v))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (c, k, v))
