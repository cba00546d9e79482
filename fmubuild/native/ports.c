/*
 * The shared port block of an instance (ports.h). Values are copied with memcpy: the block is a Python
 * bytearray, whose bytes need not be aligned for a double.
 */
#include "ports.h"

#include <math.h>
#include <string.h>

static uint32_t word(const unsigned char *block, size_t offset)
{
    uint32_t w;
    memcpy(&w, block + offset, sizeof w);
    return w;
}

int sarc_ports_open(sarc_ports *p, unsigned char *block, size_t size)
{
    memset(p, 0, sizeof *p);
    if (block == NULL || size < SARC_PORTS_REFS || word(block, 0) != SARC_PORTS_MAGIC || word(block, 12) != 0)
        return 0;
    size_t n_in = word(block, 4), n_out = word(block, 8), n = n_in + n_out;
    size_t flags = (SARC_PORTS_REFS + 4 * n + 7) / 8 * 8;
    if (n_in > size || n_out > size || flags + 8 + 8 * n != size)
        return 0;
    p->block = block;
    p->flags = block + flags;
    p->n_in = n_in;
    p->n_out = n_out;
    return 1;
}

/* the slot of port vr among slots [from, to), or -1 */
static long slot(const sarc_ports *p, uint32_t vr, size_t from, size_t to)
{
    for (size_t i = from; i < to; i++)
        if (word(p->block, SARC_PORTS_REFS + 4 * i) == vr)
            return (long)i;
    return -1;
}

static unsigned char *value(const sarc_ports *p, long i) { return p->flags + 8 + 8 * (size_t)i; }

int sarc_ports_set(const sarc_ports *p, const uint32_t vr[], size_t n, const double v[])
{
    if (p->block == NULL || !p->flags[SARC_PORTS_SETTABLE])
        return 0;
    if (n == 0) /* nothing is set: the outputs stay current */
        return 1;
    size_t all = p->n_out + p->n_in;
    double sum = 0.0;
    for (size_t i = 0; i < n; i++) {
        sum += v[i];
        if (!isfinite(v[i]) || slot(p, vr[i], p->n_out, all) < 0)
            return 0;
    }
    if (!isfinite(sum)) /* the slave notes a set whose sum is not finite: its next step checks every input */
        return 0;
    for (size_t i = 0; i < n; i++)
        memcpy(value(p, slot(p, vr[i], p->n_out, all)), &v[i], sizeof v[i]);
    p->flags[SARC_PORTS_PENDING] = 1;
    p->flags[SARC_PORTS_STALE] = 1;
    return 1;
}

int sarc_ports_get(const sarc_ports *p, const uint32_t vr[], size_t n, double out[])
{
    if (p->block == NULL || p->flags[SARC_PORTS_STALE])
        return 0;
    size_t all = p->n_out + p->n_in;
    for (size_t i = 0; i < n; i++)
        if (slot(p, vr[i], 0, all) < 0)
            return 0;
    for (size_t i = 0; i < n; i++)
        memcpy(&out[i], value(p, slot(p, vr[i], 0, all)), sizeof out[i]);
    return 1;
}
