/*
 * Unit test of the shared port block (fmubuild/native/ports.c) on its own. Run by
 * tests/launcher/test_ports.py as `ports_test BLOCK_FILE`: the file holds a block that fmus.fmi.ports
 * wrote, with inputs 7 and 3 (values 1.5, -2.0), outputs 11 and 0 (0.25, 1e300), settable and not stale.
 * Prints one line per failed check and exits 1 when any failed.
 */
#include "ports.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "check.h"

static unsigned char *read_block(const char *path, size_t *size)
{
    FILE *f = fopen(path, "rb");
    if (f == NULL)
        return NULL;
    /* one byte more than the block, so that the block starts at an odd address: nothing needs alignment */
    unsigned char *raw = calloc(1, 4097);
    *size = raw != NULL ? fread(raw + 1, 1, 4096, f) : 0;
    fclose(f);
    return raw;
}

int main(int argc, char **argv)
{
    size_t size = 0;
    unsigned char *raw = argc == 2 ? read_block(argv[1], &size) : NULL;
    if (raw == NULL) {
        fprintf(stderr, "usage: ports_test BLOCK_FILE\n");
        return 2;
    }
    unsigned char *block = raw + 1;
    sarc_ports p;
    CHECK(sarc_ports_open(&p, block, size) && p.n_in == 2 && p.n_out == 2, "open: n_in %zu n_out %zu", p.n_in,
          p.n_out);

    const uint32_t all[] = {11, 0, 7, 3}, outs[] = {0, 11};
    double got[4] = {0};
    CHECK(sarc_ports_get(&p, all, 4, got) && got[0] == 0.25 && got[1] == 1e300 && got[2] == 1.5 && got[3] == -2.0,
          "get every port: %g %g %g %g", got[0], got[1], got[2], got[3]);

    /* a set of inputs is taken, marks them pending and the outputs stale: a get then goes to the slave */
    const uint32_t in3[] = {3};
    const double v3[] = {4.0};
    CHECK(sarc_ports_set(&p, in3, 1, v3), "set input 3");
    CHECK(p.flags[SARC_PORTS_PENDING] == 1 && p.flags[SARC_PORTS_STALE] == 1, "flags after a set");
    double before[2] = {-1, -1};
    CHECK(!sarc_ports_get(&p, outs, 2, before) && before[0] == -1 && before[1] == -1, "get while stale");
    p.flags[SARC_PORTS_STALE] = 0; /* the slave computed the outputs */
    const uint32_t in_both[] = {7, 3};
    CHECK(sarc_ports_get(&p, in_both, 2, got) && got[0] == 1.5 && got[1] == 4.0, "the input set: %g %g", got[0],
          got[1]);

    /* refused sets leave the block as it was, every byte */
    unsigned char copy[4096];
    memcpy(copy, block, size);
    const uint32_t output[] = {7, 11}, unknown[] = {3, 99};
    const double two[] = {1.0, 2.0}, nan_value[] = {1.0, NAN}, inf_value[] = {INFINITY, 1.0},
                 overflow[] = {1e308, 1e308};
    CHECK(!sarc_ports_set(&p, output, 2, two), "set of an output");
    CHECK(!sarc_ports_set(&p, unknown, 2, two), "set of an unknown reference");
    CHECK(!sarc_ports_set(&p, in_both, 2, nan_value), "set of NaN");
    CHECK(!sarc_ports_set(&p, in_both, 2, inf_value), "set of inf");
    CHECK(!sarc_ports_set(&p, in_both, 2, overflow), "set whose sum overflows");
    p.flags[SARC_PORTS_SETTABLE] = 0;
    CHECK(!sarc_ports_set(&p, in_both, 2, two), "set while not settable");
    p.flags[SARC_PORTS_SETTABLE] = 1;
    CHECK(memcmp(copy, block, size) == 0, "a refused set changed the block");
    const uint32_t part_unknown[] = {0, 5};
    got[0] = -7;
    CHECK(!sarc_ports_get(&p, part_unknown, 2, got) && got[0] == -7, "get of an unknown reference");
    CHECK(sarc_ports_set(&p, in3, 0, v3) && p.flags[SARC_PORTS_STALE] == 0 && sarc_ports_get(&p, in3, 0, got),
          "empty requests change nothing");

    /* a block of another layout is none */
    sarc_ports q;
    CHECK(!sarc_ports_open(&q, block, size - 1) && q.block == NULL, "a block one byte short");
    CHECK(!sarc_ports_open(&q, block, size + 8), "a block longer than its ports");
    CHECK(!sarc_ports_open(&q, NULL, 0), "no block");
    block[0] ^= 1;
    CHECK(!sarc_ports_open(&q, block, size), "another magic");
    block[0] ^= 1;
    double none[1];
    CHECK(!sarc_ports_get(&q, in3, 1, none) && !sarc_ports_set(&q, in3, 1, v3), "an instance sharing no ports");
    free(raw);
    printf("%d failures\n", failures);
    return failures != 0;
}
