/*
 * An instance's Real port values in memory the launcher reads and writes without Python: the block the
 * slave shares (fmus/fmi/ports.py lays it out and says when which flag is set). fmi2GetReal of ports and
 * fmi2SetReal of inputs are served here in C while the flags allow it; otherwise they go to the slave.
 * Pure C: no Python, no FMI state (tests/native/ports_test.c tests it on its own).
 */
#ifndef SARC_PORTS_H
#define SARC_PORTS_H

#include <stddef.h>
#include <stdint.h>

#define SARC_PORTS_MAGIC 0x50524153u /* "SARP" */
enum { SARC_PORTS_REFS = 16 };                                           /* offset of the references */
enum { SARC_PORTS_SETTABLE = 0, SARC_PORTS_PENDING = 1, SARC_PORTS_STALE = 2 }; /* from the flags */

typedef struct {
    unsigned char *block; /* NULL: the instance shares no ports, every call goes to the slave */
    unsigned char *flags; /* settable, pending, stale; the values follow, 8 bytes on */
    size_t n_in, n_out;   /* outputs first, then inputs */
} sarc_ports;

/* p over block (size bytes) when the block has the layout of ports.py: 1; else 0 and p shares nothing. */
int sarc_ports_open(sarc_ports *p, unsigned char *block, size_t size);

/* Sets inputs vr[0..n-1] to v[] in the block, marks them pending and the outputs stale: 1. 0, with the
 * block unchanged, when the slave must take the call (no block, not settable, a reference that is no
 * input, a value or their sum not finite). */
int sarc_ports_set(const sarc_ports *p, const uint32_t vr[], size_t n, const double v[]);

/* Copies the values of ports vr[0..n-1] into out[]: 1. 0, with out[] unchanged, when the slave must
 * answer (no block, outputs stale, a reference that is no port). */
int sarc_ports_get(const sarc_ports *p, const uint32_t vr[], size_t n, double out[]);

#endif
