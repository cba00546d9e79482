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
 * What pythonfmu would crash on is checked here first, before it is called (docs/errors.md, "What the
 * launcher checks"): fmi2Instantiate decodes fmuResourceLocation itself (RFC 3986: pythonfmu only replaces
 * "%20" and cuts "file://", so a folder such as "Plant (1)" or "ü" reached it as a path that does not
 * exist, and a failed lookup of its script then made it call a NULL function), checks the folder holds
 * what pythonfmu reads, compares fmuGUID with the GUID the build recorded (resources/GUID_FILE), refuses a
 * NULL or empty instanceName and Model Exchange; a refusal is NULL and one fmi2Fatal line. Each instance
 * is the launcher's own (Instance), wrapping pythonfmu's: it carries the host's callbacks, so that
 * fmi2SetString can refuse a NULL or non-UTF-8 string, and every Get/Set function NULL arrays, with
 * fmi2Error and a line naming the cause; a NULL component is refused too.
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
#include <errno.h>
#include <libgen.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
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

#ifndef GUID_FILE /* the file of resources/ where the build records the FMU's GUID (fmubuild.launcher) */
#error "compile with -DGUID_FILE=..."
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
    /* File names are UTF-8 whatever the host's locale: the isolated configuration would take them in the
     * locale's encoding, ASCII in a host that never called setlocale (C locale), and then no module is
     * found under a folder such as /tmp/ü. Bytes that are not UTF-8 pass through (surrogateescape). */
    if (!status_exception(st))
        st = set_string(&config, &config.filesystem_encoding, "utf-8");
    if (!status_exception(st))
        st = set_string(&config, &config.filesystem_errors, "surrogateescape");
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

/* Runs `code` (Python, with the GIL) in a fresh namespace holding the n given variables -- each a UTF-8
 * string, or bytes when lens[i] >= 0 -- and copies the str it leaves in `message` into out. 1 when it
 * left one; 0 for None, or when Python cannot say (any error is cleared). */
static int python_message(const char *code, size_t nv, const char *const names[], const char *const values[],
                          const long lens[], char *out, size_t n)
{
    DIAGSYM(gil_ensure, PyGILState_Ensure);
    DIAGSYM(gil_release, PyGILState_Release);
    DIAGSYM(dict_new, PyDict_New);
    DIAGSYM(dict_set, PyDict_SetItemString);
    DIAGSYM(dict_get, PyDict_GetItemString);
    DIAGSYM(builtins, PyEval_GetBuiltins);
    DIAGSYM(from_string, PyUnicode_FromString);
    DIAGSYM(from_bytes, PyBytes_FromStringAndSize);
    DIAGSYM(as_utf8, PyUnicode_AsUTF8);
    DIAGSYM(run, PyRun_StringFlags);
    DIAGSYM(err_clear, PyErr_Clear);
    DIAGSYM(decref, Py_DecRef);

    int found = 0;
    PyGILState_STATE gil = gil_ensure();
    PyObject *ns = dict_new();
    int ok = ns != NULL && dict_set(ns, "__builtins__", builtins()) == 0;
    for (size_t i = 0; i < nv && ok; i++) {
        PyObject *v = lens[i] >= 0 ? from_bytes(values[i], (Py_ssize_t)lens[i]) : from_string(values[i]);
        ok = v != NULL && dict_set(ns, names[i], v) == 0;
        if (v != NULL)
            decref(v); /* the namespace holds it */
    }
    if (ok) {
        PyObject *r = run(code, Py_file_input, ns, ns, NULL);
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
    if (ns != NULL)
        decref(ns);
    gil_release(gil);
    return found;
}

/* The cause of a failed inner fmi2Instantiate, into out; 0 when Python gives none. */
static int diagnose(const char *uri, const char *model, char *out, size_t n)
{
    const char *const names[] = {"uri", "model"}, *const values[] = {uri ? uri : "", model};
    const long lens[] = {-1, -1};
    return python_message(DIAGNOSIS, 2, names, values, lens, out, n);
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

/* ---- instances --------------------------------------------------------------------------------- */

/* What the launcher keeps per instance: pythonfmu's component, the host's callbacks (to log its own
 * refusals through them) and the private link it may have made to the resources (fmi2Instantiate). */
#define INSTANCE_MAGIC 0x53415243u /* "SARC": tells our instances from NULL, freed or foreign pointers */
typedef struct {
    unsigned magic;
    fmi2Component inner;
    char *name;
    fmi2CallbackFunctions host;  /* as given; logger NULL when the host gave none */
    fmi2CallbackFunctions given; /* what pythonfmu gets: always a logger (proxy_logger), always memory */
    char link_dir[4096];         /* "" or the folder of the link made for pythonfmu, removed at free */
    char script[512];            /* the module slavemodule.txt names: where the model's class lives */
} Instance;

/* A message goes to the host's logger as the format itself, every '%' doubled, with no arguments: a printf
 * style logger prints the text exactly, and so does a host whose logger takes the message as plain text (a
 * Python ctypes callback, which cannot take C varargs, would otherwise print a bare "%s"). */
static void send(const fmi2CallbackFunctions *host, fmi2String name, fmi2Status status, const char *cat,
                 const char *text)
{
    char stack[4096], *buf = stack;
    size_t len = strlen(text), pct = 0;
    for (const char *c = text; *c; c++)
        pct += *c == '%';
    if (pct == 0) {
        host->logger(host->componentEnvironment, name, status, cat, text);
        return;
    }
    if (len + pct + 1 > sizeof stack && (buf = malloc(len + pct + 1)) == NULL) {
        host->logger(host->componentEnvironment, name, status, cat, "%s", text);
        return;
    }
    char *o = buf;
    for (const char *c = text; *c; c++) {
        *o++ = *c;
        if (*c == '%')
            *o++ = '%';
    }
    *o = '\0';
    host->logger(host->componentEnvironment, name, status, cat, buf);
    if (buf != stack)
        free(buf);
}

static void report(const fmi2CallbackFunctions *host, fmi2String name, fmi2Status status, const char *text)
{
    static const char *const category[] = {"logStatusOK", "logStatusWarning", "logStatusDiscard",
                                           "logStatusError", "logStatusFatal", "logStatusPending"};
    const char *cat = status >= fmi2OK && status <= fmi2Pending ? category[status] : "logStatusError";
    if (host != NULL && host->logger != NULL)
        send(host, name, status, cat, text);
    else
        fprintf(stderr, "[%s] %s: %s\n", cat, name != NULL && name[0] != '\0' ? name : "?", text);
}

static void log_fatal(const fmi2CallbackFunctions *functions, fmi2String instanceName, const char *message)
{
    report(functions, instanceName, fmi2Fatal, message);
}

/* pythonfmu hands every message (its own, the model's) to the logger as the format string, with no
 * arguments: a '%' in it (a path, a string value) would make the host's printf read arguments that do
 * not exist. The proxy passes it on escaped (send). */
static void proxy_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                         fmi2String message, ...)
{
    const Instance *inst = env;
    if (inst->host.logger != NULL)
        send(&inst->host, name, status, category != NULL ? category : "logStatusError",
             message != NULL ? message : "");
    else
        fprintf(stderr, "[%s] %s: %s\n", category != NULL ? category : "", name != NULL ? name : "?",
                message != NULL ? message : "");
}

static void instance_error(const Instance *inst, const char *fmt, ...)
{
    char text[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    report(&inst->host, inst->name, fmi2Error, text);
}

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

/* ---- the resource location (fmi2Instantiate) ----------------------------------------------------- */

static int hex(int ch)
{
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

/* Offset of the first byte that is not part of well-formed UTF-8 (RFC 3629: no overlong form, no
 * surrogate, nothing above U+10FFFF), or -1 when s is valid. */
static long utf8_error(const char *s)
{
    const unsigned char *p = (const unsigned char *)s;
    for (size_t i = 0; p[i] != 0;) {
        unsigned c = p[i];
        size_t len;
        unsigned min, cp;
        if (c < 0x80) {
            i++;
            continue;
        } else if (c >= 0xC2 && c <= 0xDF)
            len = 2, min = 0x80, cp = c & 0x1F;
        else if (c >= 0xE0 && c <= 0xEF)
            len = 3, min = 0x800, cp = c & 0x0F;
        else if (c >= 0xF0 && c <= 0xF4)
            len = 4, min = 0x10000, cp = c & 0x07;
        else
            return (long)i;
        for (size_t k = 1; k < len; k++) {
            if ((p[i + k] & 0xC0) != 0x80)
                return (long)i;
            cp = cp << 6 | (p[i + k] & 0x3F);
        }
        if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF))
            return (long)i;
        i += len;
    }
    return -1;
}

static int is_dir(const char *p)
{
    struct stat st;
    return stat(p, &st) == 0 && S_ISDIR(st.st_mode);
}

/* The folder fmuResourceLocation names, into out; 0 and the reason in why when it names none.
 * RFC 3986 / RFC 8089: file:///abs, file:/abs and file://localhost/abs (scheme and host in any case);
 * the path ends at '?' or '#' and its %XX are decoded to bytes (UTF-8 for non-ASCII names, as Python's
 * Path.as_uri and libcosim write them). Some hosts write the path unencoded ("file:///tmp/Plant (1)"):
 * when the decoded path is no folder but the text as written is, that is the folder. A plain absolute
 * path, which pythonfmu accepted, is taken as written. */
static int resource_folder(const char *uri, char *out, size_t n, char *why, size_t wn)
{
    if (uri == NULL) {
        snprintf(why, wn, "fmuResourceLocation is NULL; FMI 2.0 requires the file: URI of the FMU's "
                 "resources folder (e.g. file:///tmp/Plant/resources)");
        return 0;
    }
    if (uri[0] == '/') {
        /* not a URI, but what pythonfmu took as a path: taken as written, never decoded */
        if (strlen(uri) < n && is_dir(uri)) {
            snprintf(out, n, "%s", uri);
            return 1;
        }
        snprintf(why, wn, "fmuResourceLocation '%s' (a plain path, taken as written) %s", uri,
                 access(uri, F_OK) == 0 ? "is not a folder" : "does not exist");
        return 0;
    }
    if (strncasecmp(uri, "file:", 5) != 0) {
        const char *colon = strchr(uri, ':'), *slash = strchr(uri, '/');
        if (colon != NULL && (slash == NULL || colon < slash) && colon > uri)
            snprintf(why, wn, "fmuResourceLocation '%s' has the scheme '%.*s': only a local file: URI can "
                     "name the FMU's resources folder", uri, (int)(colon - uri), uri);
        else
            snprintf(why, wn, "fmuResourceLocation '%s' is a relative path, not a URI: FMI 2.0 requires the "
                     "file: URI of the FMU's resources folder (e.g. file:///tmp/Plant/resources)", uri);
        return 0;
    }
    const char *path = uri + 5;
    if (path[0] == '/' && path[1] == '/') {
        const char *authority = path + 2, *end = strchr(authority, '/');
        size_t alen = end != NULL ? (size_t)(end - authority) : strlen(authority);
        if (alen != 0 && !(alen == 9 && strncasecmp(authority, "localhost", 9) == 0)) {
            snprintf(why, wn, "fmuResourceLocation '%s' names the host '%.*s': only local files "
                     "(file:///path or file://localhost/path) can be the FMU's resources", uri, (int)alen,
                     authority);
            return 0;
        }
        path = authority + alen;
    }
    if (path[0] != '/') {
        snprintf(why, wn, "fmuResourceLocation '%s' holds no absolute path (a relative file: URI); FMI 2.0 "
                 "requires e.g. file:///tmp/Plant/resources", uri);
        return 0;
    }
    size_t len = strcspn(path, "?#"), k = 0;
    int bad = 0;
    for (size_t i = 0; i < len && k + 1 < n; i++) {
        if (path[i] == '%') {
            int hi = i + 2 < len ? hex((unsigned char)path[i + 1]) : -1;
            int lo = hi >= 0 ? hex((unsigned char)path[i + 2]) : -1;
            if (lo < 0 || (hi == 0 && lo == 0)) {
                bad = 1; /* not %XX, or %00 (no file name holds a NUL) */
                break;
            }
            out[k++] = (char)(hi << 4 | lo);
            i += 2;
        } else
            out[k++] = path[i];
    }
    out[k] = '\0';
    if (!bad && is_dir(out))
        return 1;
    char decoded[4096];
    snprintf(decoded, sizeof decoded, "%s", bad ? "(invalid percent-encoding)" : out);
    if (strlen(path) < n && is_dir(path)) {
        snprintf(out, n, "%s", path);
        return 1;
    }
    snprintf(why, wn, "fmuResourceLocation '%s' names the folder %s, which %s", uri, decoded,
             bad ? "cannot be decoded (RFC 3986: '%' must start %XX, and %00 is no file name)"
                 : access(decoded, F_OK) == 0 ? "is not a folder" : "does not exist");
    return 0;
}

/* The first line of folder/file, into out; 0 when unreadable. */
static int read_line(const char *folder, const char *file, char *out, size_t n)
{
    char p[4400];
    snprintf(p, sizeof p, "%s/%s", folder, file);
    FILE *f = fopen(p, "r");
    if (f == NULL)
        return 0;
    int ok = fgets(out, (int)n, f) != NULL;
    fclose(f);
    if (ok)
        out[strcspn(out, "\r\n")] = '\0';
    return ok && out[0] != '\0';
}

/* What pythonfmu reads from the folder, present; the GUID the build recorded, into guid. */
static int check_resources(const char *folder, char *module, size_t mn, char *guid, size_t gn, char *why,
                           size_t wn)
{
    char script[1100];
    if (!read_line(folder, "slavemodule.txt", module, mn)) {
        snprintf(why, wn, "the resources folder %s has no slavemodule.txt (it is not this FMU's resources, or "
                 "the FMU was not unzipped whole)", folder);
        return 0;
    }
    snprintf(script, sizeof script, "%s/%s.py", folder, module);
    if (access(script, R_OK) != 0) {
        snprintf(why, wn, "the resources folder %s has no readable %s.py, the script slavemodule.txt names "
                 "(the FMU was not unzipped whole)", folder, module);
        return 0;
    }
    if (!read_line(folder, GUID_FILE, guid, gn)) {
        snprintf(why, wn, "the resources folder %s has no %s (the GUID the build recorded): the FMU is "
                 "incomplete or was not built by fmubuild", folder, GUID_FILE);
        return 0;
    }
    return 1;
}

/* pythonfmu 0.7.0 (fmi2.cpp) turns the location into a path by replacing every "%20" by a space and
 * deleting "file://", nothing else, then gives it to Python as UTF-8 (PyUnicode_FromString). So it is
 * handed "file://" + the decoded path, which it maps back exactly -- unless that path holds "%20" or
 * bytes that are not UTF-8. Then it gets a link to the folder made in a fresh private directory
 * (mkdtemp, mode 0700) whose name is plain ASCII; the link lives as long as the instance. */
static int pythonfmu_location(Instance *inst, const char *folder, char *out, size_t n, char *why, size_t wn)
{
    if (strstr(folder, "%20") == NULL && utf8_error(folder) < 0) {
        snprintf(out, n, "file://%s", folder);
        return 1;
    }
    const char *tmp = getenv("TMPDIR");
    if (tmp == NULL || tmp[0] != '/' || strstr(tmp, "%20") != NULL || utf8_error(tmp) >= 0 ||
        strlen(tmp) > 1024 || !is_dir(tmp))
        tmp = "/tmp";
    snprintf(inst->link_dir, sizeof inst->link_dir, "%s/sarc_fmu_XXXXXX", tmp);
    char link[4200];
    if (mkdtemp(inst->link_dir) == NULL) {
        snprintf(why, wn, "the resources folder %s cannot be handed to pythonfmu as it is (its name holds "
                 "\"%%20\" or is not UTF-8) and no private link to it can be made in %s: %s", folder, tmp,
                 strerror(errno));
        inst->link_dir[0] = '\0';
        return 0;
    }
    snprintf(link, sizeof link, "%s/resources", inst->link_dir);
    if (symlink(folder, link) != 0) {
        snprintf(why, wn, "cannot link %s to %s for pythonfmu: %s", link, folder, strerror(errno));
        rmdir(inst->link_dir);
        inst->link_dir[0] = '\0';
        return 0;
    }
    snprintf(out, n, "file://%s", link);
    return 1;
}

static void free_instance(Instance *inst)
{
    if (inst->link_dir[0] != '\0') {
        char link[4200];
        snprintf(link, sizeof link, "%s/resources", inst->link_dir);
        unlink(link);
        rmdir(inst->link_dir);
    }
    inst->magic = 0;
    free(inst->name);
    free(inst);
}

/* ---- FMI 2.0 entry points ---------------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    /* Every argument pythonfmu would crash on (a NULL string: std::logic_error, abort) or misread (the
     * location), and every one it does not check, is checked here first: a refusal is NULL and one line
     * to the host's logger, or to stderr when it gives none. */
    char line[8192], why[6144], folder[4096], guid[256], location[4400], module[512];
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_fatal(functions, instanceName, "fmi2Instantiate: instanceName is NULL or empty; FMI 2.0 requires "
                  "a non-empty name for the instance");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        snprintf(line, sizeof line, "fmi2Instantiate: fmuType = %d (%s) is not provided: this FMU implements "
                 "Co-Simulation only (fmuType = fmi2CoSimulation = %d)", (int)fmuType,
                 fmuType == fmi2ModelExchange ? "fmi2ModelExchange" : "no fmi2Type", (int)fmi2CoSimulation);
        log_fatal(functions, instanceName, line);
        return NULL;
    }
    if (!resource_folder(fmuResourceLocation, folder, sizeof folder, why, sizeof why) ||
        !check_resources(folder, module, sizeof module, guid, sizeof guid, why, sizeof why)) {
        snprintf(line, sizeof line, "fmi2Instantiate: %s", why);
        log_fatal(functions, instanceName, line);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, guid) != 0) {
        snprintf(line, sizeof line, "fmi2Instantiate: fmuGUID %s%s%s does not match this FMU's GUID %s: the "
                 "model description the host read belongs to another build of the FMU (or to another FMU)",
                 fmuGUID ? "'" : "", fmuGUID ? fmuGUID : "is NULL and", fmuGUID ? "'" : "", guid);
        log_fatal(functions, instanceName, line);
        return NULL;
    }
    pthread_once(&load_once, load_inner);
    if (!loaded) {
        snprintf(line, sizeof line, "pythonfmu launcher: %s", load_error);
        log_fatal(functions, instanceName, line);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (inst == NULL || (inst->name = strdup(instanceName)) == NULL) {
        free(inst);
        log_fatal(functions, instanceName, "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->magic = INSTANCE_MAGIC;
    snprintf(inst->script, sizeof inst->script, "%s", module);
    if (functions != NULL)
        inst->host = *functions;
    inst->given = inst->host;
    inst->given.logger = proxy_logger;
    inst->given.componentEnvironment = inst;
    if (inst->given.allocateMemory == NULL || inst->given.freeMemory == NULL) {
        inst->given.allocateMemory = calloc;
        inst->given.freeMemory = free;
    }
    if (!pythonfmu_location(inst, folder, location, sizeof location, why, sizeof why)) {
        snprintf(line, sizeof line, "fmi2Instantiate: %s", why);
        log_fatal(functions, instanceName, line);
        free_instance(inst);
        return NULL;
    }
    inst->inner = inner.Instantiate(instanceName, fmuType, fmuGUID, location, &inst->given, visible, loggingOn);
    if (inst->inner == NULL) {
        char model[256], cause[3072];
        model_identifier(model, sizeof model);
        if (!diagnose(folder, model, cause, sizeof cause))
            snprintf(cause, sizeof cause, "pythonfmu gave no cause (run with debug logging on to see "
                     "its messages). Remedy: check the FMU's resources and the host's Python (3.10 to 3.13)");
        snprintf(line, sizeof line, "%s FMU cannot be instantiated: %s", model, cause);
        log_fatal(functions, instanceName, line);
        free_instance(inst);
        return NULL;
    }
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = c != NULL ? instance(c, "fmi2FreeInstance") : NULL; /* NULL: allowed, nothing to do */
    if (inst == NULL)
        return;
    inner.FreeInstance(inst->inner);
    free_instance(inst);
}

/* Arrays a call reads or writes: with n > 0 neither may be NULL (pythonfmu would dereference them). */
static int arrays_given(const Instance *inst, const char *function, size_t n, const void *vr, const void *values)
{
    if (n == 0 || (vr != NULL && values != NULL))
        return 1;
    instance_error(inst, "%s: %s is NULL with n = %zu", function,
                   vr == NULL ? "the value reference array vr[]" : "the value array", n);
    return 0;
}

/* Forwarded with the component unwrapped; a NULL or foreign component is refused with fmi2Error. */
#define FORWARD(name, params, args)                                                                 \
    fmi2Status fmi2##name params                                                                    \
    {                                                                                               \
        Instance *inst = instance(c, "fmi2" #name);                                                 \
        if (inst == NULL)                                                                           \
            return fmi2Error;                                                                       \
        return inner.name args;                                                                     \
    }
#define FORWARD_ARRAYS(name, params, args, vr, v)                                                   \
    fmi2Status fmi2##name params                                                                    \
    {                                                                                               \
        Instance *inst = instance(c, "fmi2" #name);                                                 \
        if (inst == NULL)                                                                           \
            return fmi2Error;                                                                       \
        if (!arrays_given(inst, "fmi2" #name, n, vr, v))                                            \
            return fmi2Error;                                                                       \
        return inner.name args;                                                                     \
    }
#define IC inst->inner

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{
    Instance *inst = instance(c, "fmi2SetString");
    if (inst == NULL || !arrays_given(inst, "fmi2SetString", n, vr, v))
        return fmi2Error;
    /* pythonfmu would set None for a NULL (and return OK), and report an unrelated error for bytes that
     * are not UTF-8 (Py_BuildValue fails, then the list holds NULL): both are refused before it is called,
     * so nothing of the call is applied. */
    for (size_t i = 0; i < n; i++) {
        if (v[i] == NULL) {
            instance_error(inst, "fmi2SetString: the value of value reference %u (element %zu) is a NULL "
                           "char*; give a string (\"\" for an empty one)", (unsigned)vr[i], i);
            return fmi2Error;
        }
        long at = utf8_error(v[i]);
        if (at >= 0) {
            instance_error(inst, "fmi2SetString: the value of value reference %u (element %zu) is not valid "
                           "UTF-8 (byte 0x%02X at offset %ld); FMI 2.0 strings are UTF-8", (unsigned)vr[i], i,
                           (unsigned)((const unsigned char *)v[i])[at], at);
            return fmi2Error;
        }
    }
    return inner.SetString(inst->inner, vr, n, v);
}

/* Asked of the model's class (BlockSlave.state_problem): why the bytes cannot be one of its states
 * (header, size, checksum, field encoding), or None. The format lives in the FMU's Python code only. */
static const char STATE_CHECK[] =
    "import sys\n"
    "check = getattr(getattr(sys.modules.get(script), model, None), 'state_problem', None)\n"
    "message = check(data) if check is not None else None\n";

/* 1 and the reason in why when the FMU's own code refuses the bytes; 0 when it accepts them or cannot
 * say (then pythonfmu is called as before, and fmi2SetFMUstate checks them). Takes the GIL. */
static int state_problem(const Instance *inst, const fmi2Byte *b, size_t size, char *why, size_t wn)
{
    char model[256];
    model_identifier(model, sizeof model);
    const char *const names[] = {"script", "model", "data"}, *const values[] = {inst->script, model, b ? b : ""};
    const long lens[] = {-1, -1, (long)size};
    return python_message(STATE_CHECK, 3, names, values, lens, why, wn);
}

/* pythonfmu's fmi2DeSerializeFMUstate accepts any bytes (it calls the class, where a refusal cannot be
 * reported): bytes that are no state of this FMU are refused here, with the reason, before it is called. */
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t size, fmi2FMUstate *s)
{
    Instance *inst = instance(c, "fmi2DeSerializeFMUstate");
    if (inst == NULL)
        return fmi2Error;
    if ((b == NULL && size > 0) || s == NULL) {
        instance_error(inst, "fmi2DeSerializeFMUstate: %s is NULL", s == NULL ? "the FMUstate pointer" : "the byte array");
        return fmi2Error;
    }
    char why[2048];
    if (state_problem(inst, b, size, why, sizeof why)) {
        instance_error(inst, "fmi2DeSerializeFMUstate: %s", why);
        return fmi2Error;
    }
    return inner.DeSerializeFMUstate(inst->inner, b, size, s);
}

FORWARD(SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]),
        (IC, on, n, cat))
FORWARD(SetupExperiment,
        (fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0, fmi2Boolean stopDef,
         fmi2Real tStop),
        (IC, tolDef, tol, t0, stopDef, tStop))
FORWARD(EnterInitializationMode, (fmi2Component c), (IC))
FORWARD(ExitInitializationMode, (fmi2Component c), (IC))
FORWARD(Terminate, (fmi2Component c), (IC))
FORWARD(Reset, (fmi2Component c), (IC))
FORWARD_ARRAYS(GetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(GetInteger, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(GetBoolean, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(GetString, (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(SetReal, (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(SetInteger,
               (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]),
               (IC, vr, n, v), vr, v)
FORWARD_ARRAYS(SetBoolean,
               (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]),
               (IC, vr, n, v), vr, v)
FORWARD(GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (IC, s))
FORWARD(SetFMUstate, (fmi2Component c, fmi2FMUstate s), (IC, s))
FORWARD(FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (IC, s))
FORWARD(SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (IC, s, size))
FORWARD(SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t size),
        (IC, s, b, size))
FORWARD(GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vu[], size_t nu, const fmi2ValueReference vk[],
         size_t nk, const fmi2Real dvk[], fmi2Real dvu[]),
        (IC, vu, nu, vk, nk, dvk, dvu))
FORWARD(SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         const fmi2Real v[]),
        (IC, vr, n, order, v))
FORWARD(GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer order[],
         fmi2Real v[]),
        (IC, vr, n, order, v))
FORWARD(DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior), (IC, t, h, noSetPrior))
FORWARD(CancelStep, (fmi2Component c), (IC))
FORWARD(GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *v), (IC, k, v))
FORWARD(GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *v), (IC, k, v))
FORWARD(GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *v), (IC, k, v))
FORWARD(GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v), (IC, k, v))
FORWARD(GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *v), (IC, k, v))
