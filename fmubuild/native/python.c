/*
 * Which Python an FMU runs on, and its start.
 *
 * A Python host (fmpy and other Python tools) has its interpreter in the global scope: it is used as it
 * is. Otherwise libpython is loaded RTLD_GLOBAL, so that Python's own extension modules (math, _struct,
 * ...) resolve its symbols even when the host loaded the FMU RTLD_LOCAL (FMI Library, libcosim): the one
 * named by $SARC_FMU_LIBPYTHON (an explicit override), else the runtime the FMU carries beside the
 * launcher (binaries/linux64/python/, fmubuild/runtime.py). Nothing else is tried: a missing or broken
 * runtime is one fatal line with the cause and the remedy, never a quiet start of another Python.
 * Python is never finalized nor unloaded: extension modules cannot be unloaded safely, and several FMUs
 * share one interpreter.
 */
#define _GNU_SOURCE 1
#include <Python.h> /* the full API: PyConfig is not part of the stable one */

#include "python.h"
#include "text.h"

#include <dlfcn.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef SARC_BUNDLED_LIBS /* the libraries of the runtime that libpython and its modules link, ':'-separated */
#error "compile with -DSARC_BUNDLED_LIBS=... (fmubuild.runtime.BUNDLED_LIBS)"
#endif

#define STR_(x) #x
#define STR(x) STR_(x)
#define PYVER STR(PY_MAJOR_VERSION) "." STR(PY_MINOR_VERSION)
#define PYVER_NODOT STR(PY_MAJOR_VERSION) STR(PY_MINOR_VERSION)

/* the floor of the bundled runtime and of the launcher (both built for it) */
#define REMEDY                                                                                      \
    "Remedy: unzip the FMU whole (binaries/linux64/python/ is the Python runtime it carries, for Linux "  \
    "x86-64 with glibc >= 2.28), or load the FMU from a Python 3.10-3.13 host (fmpy), or set "            \
    "SARC_FMU_LIBPYTHON to a shared libpython " PYVER " (e.g. /usr/lib/x86_64-linux-gnu/libpython" PYVER  \
    ".so.1.0)."

struct sarc_python py;

/* The runtime's files, relative to its folder <dir>/python (fmubuild/runtime.py lays them out). */
struct runtime {
    char *home, *lib, *zip, *dynload, *exe;
};

static void free_runtime(struct runtime *rt)
{
    free(rt->home), free(rt->lib), free(rt->zip), free(rt->dynload), free(rt->exe);
}

static int locate_runtime(const char *dir, struct runtime *rt)
{
    rt->home = sarc_format("%s/python", dir);
    if (rt->home == NULL)
        return 0;
    rt->lib = sarc_format("%s/lib/libpython" PYVER ".so.1.0", rt->home);
    rt->zip = sarc_format("%s/lib/python" PYVER_NODOT ".zip", rt->home);
    rt->dynload = sarc_format("%s/lib/python" PYVER "/lib-dynload", rt->home);
    /* an absolute executable inside the runtime (it need not exist): nothing is probed relative to the
     * host's working directory */
    rt->exe = sarc_format("%s/bin/python" PYVER, rt->home);
    return rt->lib != NULL && rt->zip != NULL && rt->dynload != NULL && rt->exe != NULL;
}

/* The libraries libpython links, from the runtime's lib/, loaded first by absolute path so that their
 * sonames resolve; 0 and *error naming the first that does not load. */
static int load_bundled_libs(const struct runtime *rt, char **error)
{
    const char *list = SARC_BUNDLED_LIBS;
    while (*list != '\0') {
        size_t len = strcspn(list, ":");
        char *path = sarc_format("%s/lib/%.*s", rt->home, (int)len, list);
        if (path == NULL)
            return 0;
        if (dlopen(path, RTLD_NOW | RTLD_GLOBAL) == NULL) {
            *error = sarc_format("no usable Python runtime: the FMU's runtime is broken, %s does not load (%s). "
                                 REMEDY, path, dlerror());
            free(path);
            return 0;
        }
        free(path);
        list += len + (list[len] == ':');
    }
    return 1;
}

/* The prefix of a libpython named by $SARC_FMU_LIBPYTHON: the first folder above it holding
 * lib/python3.X/os.py (a standard library of the same version), or NULL to let Python search. */
static char *prefix_of(const char *lib)
{
    char *real = realpath(lib, NULL);
    char *dir = real != NULL ? sarc_dirname(real) : NULL;
    free(real);
    for (int up = 0; dir != NULL && up < 3; up++) {
        char *os_py = sarc_format("%s/lib/python" PYVER "/os.py", dir);
        int found = os_py != NULL && access(os_py, R_OK) == 0;
        free(os_py);
        if (found)
            return dir;
        char *parent = sarc_dirname(dir);
        free(dir);
        dir = parent;
    }
    free(dir);
    return NULL;
}

static int fill_table(void *lib, char **error)
{
    const char *missing = NULL;
#define X(name)                                                                                     \
    py.name = (__typeof__(&name))dlsym(lib, #name);                                                 \
    missing = missing == NULL && py.name == NULL ? #name : missing;
    SARC_PY_FUNCTIONS(X)
#undef X
    py.None = (PyObject *)dlsym(lib, "_Py_NoneStruct");
    missing = missing == NULL && py.None == NULL ? "_Py_NoneStruct" : missing;
    py.ByteArrayType = (PyObject *)dlsym(lib, "PyByteArray_Type");
    missing = missing == NULL && py.ByteArrayType == NULL ? "PyByteArray_Type" : missing;
    py.RuntimeError = (PyObject **)dlsym(lib, "PyExc_RuntimeError");
    missing = missing == NULL && py.RuntimeError == NULL ? "PyExc_RuntimeError" : missing;
    if (missing != NULL)
        *error = sarc_format("no usable Python runtime: its libpython lacks %s. " REMEDY, missing);
    return missing == NULL;
}

#define SYM(var, name)                                                                              \
    __typeof__(&name) var = (__typeof__(&name))dlsym(lib, #name);                                   \
    ok = ok && var != NULL;

/* Isolated start: the host's environment variables, signal handlers and working directory are left alone.
 * On the bundled runtime exactly its zipped standard library and lib-dynload are on the module path, no
 * site. File names are UTF-8 whatever the host's locale (the isolated configuration would take them in
 * the locale's encoding, ASCII in a host that never called setlocale); bytes that are not UTF-8 pass
 * through (surrogateescape). */
static int initialize(void *lib, const struct runtime *rt, const char *home, char **error)
{
    int ok = 1;
    SYM(get_version, Py_GetVersion)
    SYM(init_isolated, PyConfig_InitIsolatedConfig)
    SYM(set_string, PyConfig_SetBytesString)
    SYM(init_from_config, Py_InitializeFromConfig)
    SYM(config_clear, PyConfig_Clear)
    SYM(status_exception, PyStatus_Exception)
    SYM(list_append, PyWideStringList_Append)
    SYM(decode, Py_DecodeLocale)
    SYM(raw_free, PyMem_RawFree)
    SYM(save_thread, PyEval_SaveThread)
    if (!ok) {
        *error = sarc_format("no usable Python runtime: its libpython lacks the embedding API. " REMEDY);
        return 0;
    }
    /* PyConfig is laid out as in the headers the launcher is compiled with */
    const char *version = get_version();
    if (strncmp(version, PYVER ".", strlen(PYVER ".")) != 0) {
        *error = sarc_format("no usable Python runtime: SARC_FMU_LIBPYTHON names Python %.*s; the launcher starts "
                             "Python " PYVER " only. " REMEDY, (int)strcspn(version, " "), version);
        return 0;
    }
    PyConfig config;
    init_isolated(&config);
    PyStatus st = set_string(&config, &config.filesystem_encoding, "utf-8");
    if (!status_exception(st))
        st = set_string(&config, &config.filesystem_errors, "surrogateescape");
    if (rt != NULL) {
        config.site_import = 0;
        config.install_signal_handlers = 0;
        config.write_bytecode = 0;
        config.pathconfig_warnings = 0;
        config.module_search_paths_set = 1;
        if (!status_exception(st))
            st = set_string(&config, &config.home, rt->home);
        if (!status_exception(st))
            st = set_string(&config, &config.executable, rt->exe);
        if (!status_exception(st))
            st = set_string(&config, &config.program_name, rt->exe);
        const char *paths[] = {rt->zip, rt->dynload};
        for (size_t i = 0; i < 2 && !status_exception(st); i++) {
            wchar_t *w = decode(paths[i], NULL);
            if (w == NULL) {
                config_clear(&config);
                *error = sarc_format("no usable Python runtime: the path %s cannot be decoded. " REMEDY, paths[i]);
                return 0;
            }
            st = list_append(&config.module_search_paths, w);
            raw_free(w);
        }
    } else {
        config.install_signal_handlers = 0;
        if (home != NULL && !status_exception(st))
            st = set_string(&config, &config.home, home);
    }
    if (!status_exception(st))
        st = init_from_config(&config);
    config_clear(&config);
    if (status_exception(st)) {
        *error = sarc_format("no usable Python runtime: Python initialization failed: %s%s%s. " REMEDY,
                             st.func ? st.func : "", st.func ? ": " : "", st.err_msg ? st.err_msg : "(no message)");
        return 0;
    }
    save_thread(); /* the GIL stays free between calls; each call takes it (PyGILState_Ensure) */
    return 1;
}

int sarc_python_start(const char *dir, char **error)
{
    *error = NULL;
    void *in_process = dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    if (in_process != NULL && ((int (*)(void))in_process)())
        return fill_table(RTLD_DEFAULT, error);
    const char *override = getenv("SARC_FMU_LIBPYTHON");
    if (override != NULL && override[0] != '\0') {
        /* RTLD_GLOBAL also promotes a libpython the host already loaded RTLD_LOCAL */
        void *lib = dlopen(override, RTLD_NOW | RTLD_GLOBAL);
        if (lib == NULL) {
            *error = sarc_format("no usable Python runtime: SARC_FMU_LIBPYTHON=%s does not load (%s). " REMEDY,
                                 override, dlerror());
            return 0;
        }
        if (!fill_table(lib, error))
            return 0;
        int (*is_initialized)(void) = (int (*)(void))dlsym(lib, "Py_IsInitialized");
        if (is_initialized != NULL && is_initialized())
            return 1;
        char *home = prefix_of(override);
        int ok = initialize(lib, NULL, home, error);
        free(home);
        return ok;
    }
    struct runtime rt = {0};
    int ok = locate_runtime(dir, &rt);
    if (ok && access(rt.lib, R_OK) != 0) {
        *error = sarc_format("no usable Python runtime: the FMU's runtime is missing (%s: not found; the host has "
                             "no Python of its own and SARC_FMU_LIBPYTHON is not set). " REMEDY, rt.lib);
        ok = 0;
    }
    /* without its standard library Python's own initialization fails with a message naming no file */
    const char *part = NULL;
    if (ok && access(rt.zip, R_OK) != 0)
        part = rt.zip;
    else if (ok && access(rt.dynload, R_OK | X_OK) != 0)
        part = rt.dynload;
    if (part != NULL) {
        *error = sarc_format("no usable Python runtime: the FMU's runtime is broken, %s: not found. " REMEDY, part);
        ok = 0;
    }
    ok = ok && load_bundled_libs(&rt, error);
    void *lib = NULL;
    if (ok && (lib = dlopen(rt.lib, RTLD_NOW | RTLD_GLOBAL)) == NULL) {
        *error = sarc_format("no usable Python runtime: the FMU's runtime is broken, %s does not load (%s). " REMEDY,
                             rt.lib, dlerror());
        ok = 0;
    }
    ok = ok && fill_table(lib, error) && initialize(lib, &rt, NULL, error);
    free_runtime(&rt);
    return ok;
}
