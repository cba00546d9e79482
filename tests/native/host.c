/*
 * Minimal native FMI 2.0 co-simulation host for tests: loads each FMU binary with dlopen(RTLD_LOCAL),
 * as FMI Library based tools and OSP libcosim do, and runs a fixed-step program given on the command line.
 *
 *   host H NSTEPS ITEM...
 *     fmu NAME BINARY RESOURCE_URI GUID   load and instantiate (in this order)
 *     set NAME VR VALUE                   real start value, set before initialization
 *     copy SRC VR DST VR                  per macro step, in the order given: real output -> input
 *     step NAME                           per macro step: fmi2DoStep(t, H)
 *     print                               per macro step: print the row "t_k out-values..." (%.17g)
 *     out NAME VR                         a column of the output table
 * The per-step program (copy, step and print items, in the order given) runs at t_k = k H,
 * k = 0..NSTEPS-1. Exit status 0 only if every call returned fmi2OK or fmi2Warning and the FMUs were
 * freed and unloaded.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_FMUS 8
#define MAX_ITEMS 64

typedef struct {
    const char *name;
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2DoStepTYPE *do_step;
} Fmu;

typedef struct {
    char kind; /* 'c' copy, 's' step, 'p' print */
    int src, dst;
    fmi2ValueReference svr, dvr;
} Item;

static Fmu fmus[MAX_FMUS];
static int nfmus;

__attribute__((format(printf, 5, 6)))
static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                   fmi2String msg, ...)
{
    (void)env;
    va_list ap;
    va_start(ap, msg);
    fprintf(stderr, "[%s|%d|%s] ", inst ? inst : "?", (int)st, cat ? cat : "");
    vfprintf(stderr, msg, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

__attribute__((format(printf, 1, 2)))
static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(2);
}

static void check(fmi2Status st, const char *what, const Fmu *f)
{
    if (st > fmi2Warning)
        die("%s of %s returned status %d", what, f->name, (int)st);
}

static int find(const char *name)
{
    for (int i = 0; i < nfmus; i++)
        if (strcmp(fmus[i].name, name) == 0)
            return i;
    die("unknown FMU %s", name);
    return -1;
}

static void *sym(Fmu *f, const char *name)
{
    void *p = dlsym(f->lib, name);
    if (p == NULL)
        die("%s: no symbol %s", f->name, name);
    return p;
}

int main(int argc, char **argv)
{
    if (argc < 3)
        die("usage: host H NSTEPS ITEM...");
    double h = atof(argv[1]);
    long nsteps = atol(argv[2]);
    Item items[MAX_ITEMS];
    int nitems = 0, nouts = 0, outf[MAX_ITEMS];
    fmi2ValueReference outvr[MAX_ITEMS];

    for (int i = 3; i < argc;) {
        const char *kw = argv[i];
        if (strcmp(kw, "fmu") == 0 && i + 4 < argc && nfmus < MAX_FMUS) {
            Fmu *f = &fmus[nfmus++];
            f->name = argv[i + 1];
            f->lib = dlopen(argv[i + 2], RTLD_NOW | RTLD_LOCAL);
            if (f->lib == NULL)
                die("dlopen %s: %s", argv[i + 2], dlerror());
            f->instantiate = sym(f, "fmi2Instantiate");
            f->free_instance = sym(f, "fmi2FreeInstance");
            f->setup = sym(f, "fmi2SetupExperiment");
            f->enter_init = sym(f, "fmi2EnterInitializationMode");
            f->exit_init = sym(f, "fmi2ExitInitializationMode");
            f->terminate = sym(f, "fmi2Terminate");
            f->get_real = sym(f, "fmi2GetReal");
            f->set_real = sym(f, "fmi2SetReal");
            f->do_step = sym(f, "fmi2DoStep");
            f->c = f->instantiate(f->name, fmi2CoSimulation, argv[i + 4], argv[i + 3], &callbacks,
                                  fmi2False, fmi2False);
            if (f->c == NULL)
                die("fmi2Instantiate of %s failed", f->name);
            check(f->setup(f->c, fmi2False, 0.0, 0.0, fmi2False, 0.0), "fmi2SetupExperiment", f);
            check(f->enter_init(f->c), "fmi2EnterInitializationMode", f);
            i += 5;
        } else if (strcmp(kw, "set") == 0 && i + 3 < argc) {
            Fmu *f = &fmus[find(argv[i + 1])];
            fmi2ValueReference vr = (fmi2ValueReference)atol(argv[i + 2]);
            fmi2Real v = atof(argv[i + 3]);
            check(f->set_real(f->c, &vr, 1, &v), "fmi2SetReal", f);
            i += 4;
        } else if (strcmp(kw, "copy") == 0 && i + 4 < argc && nitems < MAX_ITEMS) {
            items[nitems++] = (Item){'c', find(argv[i + 1]), find(argv[i + 3]),
                                     (fmi2ValueReference)atol(argv[i + 2]),
                                     (fmi2ValueReference)atol(argv[i + 4])};
            i += 5;
        } else if (strcmp(kw, "step") == 0 && i + 1 < argc && nitems < MAX_ITEMS) {
            items[nitems++] = (Item){'s', find(argv[i + 1]), 0, 0, 0};
            i += 2;
        } else if (strcmp(kw, "print") == 0 && nitems < MAX_ITEMS) {
            items[nitems++] = (Item){'p', 0, 0, 0, 0};
            i += 1;
        } else if (strcmp(kw, "out") == 0 && i + 2 < argc && nouts < MAX_ITEMS) {
            outf[nouts] = find(argv[i + 1]);
            outvr[nouts++] = (fmi2ValueReference)atol(argv[i + 2]);
            i += 3;
        } else {
            die("bad item at argument %d (%s)", i, kw);
        }
    }
    for (int k = 0; k < nfmus; k++)
        check(fmus[k].exit_init(fmus[k].c), "fmi2ExitInitializationMode", &fmus[k]);

    for (long n = 0; n < nsteps; n++) {
        double t = (double)n * h;
        for (int j = 0; j < nitems; j++) {
            Item *it = &items[j];
            if (it->kind == 'c') {
                fmi2Real v;
                check(fmus[it->src].get_real(fmus[it->src].c, &it->svr, 1, &v), "fmi2GetReal",
                      &fmus[it->src]);
                check(fmus[it->dst].set_real(fmus[it->dst].c, &it->dvr, 1, &v), "fmi2SetReal",
                      &fmus[it->dst]);
                continue;
            }
            if (it->kind == 'p') {
                printf("%.17g", t);
                for (int o = 0; o < nouts; o++) {
                    fmi2Real v;
                    check(fmus[outf[o]].get_real(fmus[outf[o]].c, &outvr[o], 1, &v), "fmi2GetReal",
                          &fmus[outf[o]]);
                    printf(" %.17g", v);
                }
                putchar('\n');
                continue;
            }
            check(fmus[it->src].do_step(fmus[it->src].c, t, h, fmi2True), "fmi2DoStep",
                  &fmus[it->src]);
        }
    }
    for (int k = 0; k < nfmus; k++) {
        check(fmus[k].terminate(fmus[k].c), "fmi2Terminate", &fmus[k]);
        fmus[k].free_instance(fmus[k].c);
        if (dlclose(fmus[k].lib) != 0)
            die("dlclose %s: %s", fmus[k].name, dlerror());
    }
    fflush(stdout);
    return 0;
}
