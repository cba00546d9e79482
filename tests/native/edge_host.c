/*
 * A native FMI 2.0 host for the edges of the FMI API: NULL pointers, state buffers of the wrong size, states
 * passed back to be overwritten, sizes above 2^63, value reference 4294967295. tests/launcher/test_launcher.py builds
 * it (and the launcher) with -fsanitize=address,undefined, so a read or write past a buffer is a test failure.
 *
 *   edge_host BINARY URI GUID SCENARIO [N]
 * prints "<check> <status>" per call (0 OK ... 4 fatal), "log <status> <category> <message>" per message, and
 * "rss_kb <before> <after>" for the reuse scenario; exit status 0 when it got to its end.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "fmi2Functions.h"

__attribute__((format(printf, 5, 6)))
static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat, fmi2String msg, ...)
{
    (void)env, (void)inst;
    va_list ap;
    va_start(ap, msg);
    printf("log %d %s ", (int)st, cat ? cat : "(null)");
    vprintf(msg, ap);
    putchar('\n');
    va_end(ap);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
static void *lib;

#define F(name) ((fmi2##name##TYPE *)sym("fmi2" #name))
static void *sym(const char *name)
{
    void *p = dlsym(lib, name);
    if (p == NULL) {
        fprintf(stderr, "no symbol %s\n", name);
        exit(2);
    }
    return p;
}

static void show(const char *check, fmi2Status st)
{
    printf("%s %d\n", check, (int)st);
    fflush(stdout);
}

static long rss_kb(void)
{
    long pages = 0, resident = 0;
    FILE *f = fopen("/proc/self/statm", "r");
    if (f != NULL && fscanf(f, "%ld %ld", &pages, &resident) != 2)
        resident = 0;
    if (f != NULL)
        fclose(f);
    return resident * (sysconf(_SC_PAGESIZE) / 1024);
}

static void nulls(fmi2Component c)
{
    fmi2FMUstate s = NULL;
    const fmi2String cats[] = {"logStatusError", NULL, "logAll"};
    show("debuglogging_null_array", F(SetDebugLogging)(c, fmi2True, 3, NULL));
    show("debuglogging_null_element", F(SetDebugLogging)(c, fmi2True, 3, cats));
    show("debuglogging_none", F(SetDebugLogging)(c, fmi2True, 0, NULL));
    show("getstate_null", F(GetFMUstate)(c, NULL));
    show("freestate_null", F(FreeFMUstate)(c, NULL));
    show("freestate_null_state", F(FreeFMUstate)(c, &s));
    show("setstate_null", F(SetFMUstate)(c, NULL));
    show("getstate", F(GetFMUstate)(c, &s));
    size_t n = 0;
    show("size_null", F(SerializedFMUstateSize)(c, s, NULL));
    show("size_null_state", F(SerializedFMUstateSize)(c, NULL, &n));
    show("serialize_null", F(SerializeFMUstate)(c, s, NULL, 16));
    show("deserialize_null_bytes", F(DeSerializeFMUstate)(c, NULL, 16, &s));
    show("deserialize_null_state", F(DeSerializeFMUstate)(c, "x", 1, NULL));
    fmi2Real r;
    fmi2Boolean b;
    fmi2Status st;
    fmi2Integer i;
    fmi2String str;
    show("realstatus_null", F(GetRealStatus)(c, fmi2LastSuccessfulTime, NULL));
    show("realstatus", F(GetRealStatus)(c, fmi2LastSuccessfulTime, &r));
    show("booleanstatus_null", F(GetBooleanStatus)(c, fmi2Terminated, NULL));
    show("booleanstatus", F(GetBooleanStatus)(c, fmi2Terminated, &b));
    show("status_null", F(GetStatus)(c, fmi2DoStepStatus, NULL));
    show("status", F(GetStatus)(c, fmi2DoStepStatus, &st));
    show("integerstatus", F(GetIntegerStatus)(c, fmi2DoStepStatus, &i));
    show("stringstatus", F(GetStringStatus)(c, fmi2PendingStatus, &str));
    show("freestate", F(FreeFMUstate)(c, &s));
    show("freed_state_is_null", s == NULL ? fmi2OK : fmi2Error);
}

/* the buffer past the state is never read nor written: its canary bytes stay */
static void serialize(fmi2Component c)
{
    fmi2FMUstate s = NULL, back = NULL;
    size_t n = 0;
    show("getstate", F(GetFMUstate)(c, &s));
    show("size", F(SerializedFMUstateSize)(c, s, &n));
    printf("state_bytes %zu\n", n);
    size_t sizes[] = {n + 4096, n + 1, n - 1, 16};
    const char *names[] = {"serialize_larger", "serialize_one_more", "serialize_one_less", "serialize_16"};
    for (size_t k = 0; k < 4; k++) {
        unsigned char *buf = malloc(sizes[k]);
        memset(buf, 0xAA, sizes[k]);
        show(names[k], F(SerializeFMUstate)(c, s, (fmi2Byte *)buf, sizes[k]));
        size_t touched = 0;
        for (size_t j = 0; j < sizes[k]; j++)
            touched += buf[j] != 0xAA;
        printf("%s_touched %zu\n", names[k], touched);
        free(buf);
    }
    char *exact = malloc(n);
    show("serialize_exact", F(SerializeFMUstate)(c, s, exact, n));
    show("deserialize_exact", F(DeSerializeFMUstate)(c, exact, n, &back));
    show("setstate_back", F(SetFMUstate)(c, back));
    show("deserialize_cut", F(DeSerializeFMUstate)(c, exact, n / 2, &back));
    show("deserialize_huge", F(DeSerializeFMUstate)(c, exact, (size_t)1 << 63, &back));
    show("deserialize_max", F(DeSerializeFMUstate)(c, exact, SIZE_MAX, &back));
    show("deserialize_reuse", F(DeSerializeFMUstate)(c, exact, n, &back));
    free(exact);
    show("freestate", F(FreeFMUstate)(c, &s));
    show("freestate_back", F(FreeFMUstate)(c, &back));
}

static void reuse(fmi2Component c, long n)
{
    fmi2FMUstate s = NULL;
    for (int k = 0; k < 200; k++) /* warm-up: allocator and caches settle */
        F(GetFMUstate)(c, &s);
    long before = rss_kb();
    fmi2Status worst = fmi2OK;
    for (long k = 0; k < n; k++) {
        fmi2Status st = F(GetFMUstate)(c, &s);
        worst = st > worst ? st : worst;
    }
    printf("rss_kb %ld %ld\n", before, rss_kb());
    show("getstate_reused", worst);
    show("freestate", F(FreeFMUstate)(c, &s));
}

static void references(fmi2Component c)
{
    const fmi2ValueReference vr[] = {4294967295u};
    fmi2Real r = 0;
    fmi2Integer i = 0;
    show("getreal_vr_max", F(GetReal)(c, vr, 1, &r));
    show("setinteger_vr_max", F(SetInteger)(c, vr, 1, &i));
}

int main(int argc, char **argv)
{
    if (argc < 5) {
        fprintf(stderr, "usage: edge_host BINARY URI GUID SCENARIO [N]\n");
        return 2;
    }
    lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen: %s\n", dlerror());
        return 2;
    }
    fmi2Component c = F(Instantiate)("edge", fmi2CoSimulation, argv[3], argv[2], &callbacks, fmi2False, fmi2True);
    printf("instance %s\n", c ? "OK" : "NULL");
    if (c == NULL) {
        printf("end\n");
        return 0;
    }
    const char *scenario = argv[4];
    show("setup", F(SetupExperiment)(c, fmi2False, 0, 0, fmi2False, 0));
    show("enter", F(EnterInitializationMode)(c));
    show("exit", F(ExitInitializationMode)(c));
    show("step", F(DoStep)(c, 0.0, 0.0004, fmi2True));
    if (strcmp(scenario, "nulls") == 0)
        nulls(c);
    else if (strcmp(scenario, "serialize") == 0)
        serialize(c);
    else if (strcmp(scenario, "reuse") == 0)
        reuse(c, argc > 5 ? atol(argv[5]) : 1000);
    else if (strcmp(scenario, "references") == 0)
        references(c);
    show("terminate", F(Terminate)(c));
    F(FreeInstance)(c);
    printf("end\n");
    return 0;
}
