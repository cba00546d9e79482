/*
 * The launcher's core as its files share it: an instance, its slave's methods, and the helpers every call
 * into the slave goes through. launcher.c holds the instances, their messages and their life cycle;
 * values.c the get and set calls; states.c the FMU states. Nothing here is exported from the library
 * (-fvisibility=hidden): the FMI functions of fmi2.c are its only interface.
 */
#ifndef SARC_CORE_H
#define SARC_CORE_H

#include "python.h" /* first: Python.h sets the feature macros of the C headers */
#include "launcher.h"
#include "ports.h"

/* the slave's methods, by enum method */
extern const char *const METHOD[M_COUNT];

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
    PyObject *port_owner;       /* the slave's port block (a bytearray), held while ports points into it */
    sarc_ports ports;           /* its Real ports, served in C while its flags allow (ports.h) */
    fmi2Real last_successful_time;
    fmi2Boolean terminated;     /* a step was discarded: fmi2GetBooleanStatus(fmi2Terminated) */
} Instance;

/* The instance behind c, or NULL (and a line on stderr: there is no logger to use) when c is none. */
Instance *instance(fmi2Component c, const char *function);
/* An instance able to call Python: its slave exists (a failed fmi2Reset leaves none); else NULL after the
 * refusal line. */
Instance *live(fmi2Component c, const char *function);
/* inst when the pointer argument p (`what`) is given; NULL, after the refusal line, when p is NULL (or inst) */
Instance *given(Instance *inst, const char *function, const void *p, const char *what);

/* The launcher's own line (a refusal), whatever the logging setting; text is freed. NULL text: memory ran
 * out while writing it. Returns status. */
fmi2Status report(const fmi2CallbackFunctions *host, const char *name, fmi2Status status, char *text);
#define REFUSE(inst, status, ...) report(&(inst)->host, (inst)->name, status, sarc_format(__VA_ARGS__))

/* Forwards and empties the slave's log queue (with the GIL, no exception pending). */
void drain(Instance *inst);

/* Py_DecRef(*o) when *o is set; *o becomes NULL. */
void clear(PyObject **o);

/* slave.<m>(the argc arguments) with the GIL held: the result, or NULL with an exception set. The
 * arguments are new references, consumed; a NULL one (its creation failed) has set an exception. */
PyObject *call(Instance *inst, enum method m, int argc, PyObject *a, PyObject *b, PyObject *c);

/* The end of every call into the slave: its result (a new reference, or NULL for the pending exception,
 * fmi2Fatal) checked and released, its messages forwarded, the GIL released. */
fmi2Status finish(Instance *inst, PyGILState_STATE gil, PyObject *result, enum method m);

#endif
