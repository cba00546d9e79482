/*
 * A native FMI 2.0 host for tests of hostile call arguments: loads one FMU binary with dlopen(RTLD_LOCAL)
 * and calls fmi2Instantiate with exactly the arguments given, then the calls listed, printing each status.
 * A crash of the FMU is a crash of this process (the tests run it as a subprocess).
 *
 *   args_host BINARY NAME TYPE GUID URI CALLBACKS [CALL...]
 *     NAME, GUID, URI   a string, or @null for a NULL pointer
 *     TYPE              cs (fmi2CoSimulation) or me (fmi2ModelExchange)
 *     CALLBACKS         logger (a logger that prints to stderr), nologger (a struct whose logger is NULL),
 *                       null (no struct: a NULL pointer)
 *   CALLs, on the instance:
 *     setstring VR VALUE   one string; VALUE is text, @null, or @hex:<bytes in hex> (e.g. @hex:41ff)
 *     getstring VR         prints "string VR <value>"
 *     nullarrays           fmi2GetReal/SetReal/GetString/SetString with NULL arrays and n = 1
 *     nullcomponent        fmi2DoStep and fmi2GetReal on a NULL component
 * Prints "instance NULL" or "instance OK", then "<function> <status>" per call; exit status 0 when the
 * process got to its end.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

__attribute__((format(printf, 5, 6)))
static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat, fmi2String msg,
                   ...)
{
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s|%d|%s] ", inst ? inst : "(null)", (int)st, cat ? cat : "");
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static const fmi2CallbackFunctions with_logger = {logger, calloc, free, NULL, NULL};
static const fmi2CallbackFunctions without_logger = {NULL, calloc, free, NULL, NULL};

static const char *arg(const char *s) { return strcmp(s, "@null") == 0 ? NULL : s; }

static void *sym(void *lib, const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "no symbol %s\n", name);
        exit(2);
    }
    return p;
}

/* "@hex:41ff" -> bytes, NUL-terminated, in a static buffer */
static const char *value(const char *s)
{
    static char buf[256];
    if (strncmp(s, "@hex:", 5) != 0)
        return arg(s);
    size_t k = 0;
    for (const char *p = s + 5; p[0] && p[1] && k + 1 < sizeof buf; p += 2) {
        unsigned b;
        sscanf(p, "%2x", &b);
        buf[k++] = (char)b;
    }
    buf[k] = '\0';
    return buf;
}

int main(int argc, char **argv)
{
    if (argc < 7) {
        fprintf(stderr, "usage: args_host BINARY NAME TYPE GUID URI CALLBACKS [CALL...]\n");
        return 2;
    }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", argv[1], dlerror());
        return 2;
    }
    fmi2InstantiateTYPE *instantiate = sym(lib, "fmi2Instantiate");
    fmi2FreeInstanceTYPE *free_instance = sym(lib, "fmi2FreeInstance");
    fmi2SetStringTYPE *set_string = sym(lib, "fmi2SetString");
    fmi2GetStringTYPE *get_string = sym(lib, "fmi2GetString");
    fmi2GetRealTYPE *get_real = sym(lib, "fmi2GetReal");
    fmi2SetRealTYPE *set_real = sym(lib, "fmi2SetReal");
    fmi2DoStepTYPE *do_step = sym(lib, "fmi2DoStep");
    const fmi2CallbackFunctions *cb = strcmp(argv[6], "null") == 0       ? NULL
                                      : strcmp(argv[6], "nologger") == 0 ? &without_logger
                                                                         : &with_logger;
    fmi2Type type = strcmp(argv[3], "me") == 0 ? fmi2ModelExchange : fmi2CoSimulation;
    fmi2Component c = instantiate(arg(argv[2]), type, arg(argv[4]), arg(argv[5]), cb, fmi2False, fmi2False);
    printf("instance %s\n", c == NULL ? "NULL" : "OK");
    fflush(stdout);
    for (int i = 7; i < argc; i++) {
        if (strcmp(argv[i], "setstring") == 0 && i + 2 < argc && c != NULL) {
            fmi2ValueReference vr = (fmi2ValueReference)atol(argv[i + 1]);
            fmi2String v = value(argv[i + 2]);
            printf("fmi2SetString %d\n", (int)set_string(c, &vr, 1, &v));
            i += 2;
        } else if (strcmp(argv[i], "getstring") == 0 && i + 1 < argc && c != NULL) {
            fmi2ValueReference vr = (fmi2ValueReference)atol(argv[i + 1]);
            fmi2String v = NULL;
            fmi2Status st = get_string(c, &vr, 1, &v);
            printf("fmi2GetString %d\nstring %u %s\n", (int)st, (unsigned)vr, st == fmi2OK && v ? v : "(none)");
            i += 1;
        } else if (strcmp(argv[i], "nullarrays") == 0 && c != NULL) {
            fmi2ValueReference vr = 0;
            fmi2Real r = 0.0;
            printf("fmi2GetReal %d\n", (int)get_real(c, NULL, 1, &r));
            printf("fmi2SetReal %d\n", (int)set_real(c, &vr, 1, NULL));
            printf("fmi2GetString %d\n", (int)get_string(c, &vr, 1, NULL));
            printf("fmi2SetString %d\n", (int)set_string(c, NULL, 1, NULL));
        } else if (strcmp(argv[i], "nullcomponent") == 0) {
            fmi2ValueReference vr = 0;
            fmi2Real r = 0.0;
            printf("fmi2DoStep %d\n", (int)do_step(NULL, 0.0, 1e-3, fmi2True));
            printf("fmi2GetReal %d\n", (int)get_real(NULL, &vr, 1, &r));
        } else {
            fprintf(stderr, "unknown or misplaced call %s\n", argv[i]);
            return 2;
        }
        fflush(stdout);
    }
    if (c != NULL)
        free_instance(c);
    printf("end\n");
    return 0;
}
