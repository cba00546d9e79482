/* The master's stepping loop over FMUs, compiled: the calls of orchestrate/cosim/master.py's Python loop,
 * made through the FMI function pointers fmpy loaded, with no Python between them.
 *
 * The Python side (orchestrate/cosim/compiled.py) lays the plan out as a program: per phase (one per
 * divisor of the largest rate factor P, as master._phases) a list of operations, each one FMI call of one
 * unit (a bound FMU) or the recording of the exchange row. sarc_loop_run steps the grid instants
 * [k_begin, k_end) and returns to Python at the instants Python handles: signal events, divergence scans,
 * record windows, progress. A unit's call is the Python loop's, argument for argument, and its routed
 * inputs are computed as routed() computes them (an unconverted value copied, a converted one
 * x * factor + offset, rounded twice: this file is compiled with -ffp-contract=off), so both loops give
 * the same numbers bit for bit.
 *
 * It knows nothing of Python and is called with the GIL held (ctypes.PyDLL): a Python FMU's call re-enters
 * the interpreter at once, and a signal handler that runs there sets *stop, which is read at the top of
 * every instant, where the Python loop reads its list of pending signals. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

typedef int (*real_io)(void *instance, const unsigned int *vr, size_t n, double *values);
typedef int (*do_step)(void *instance, double t, double h, int no_set_prior);

/* One FMU as bound to the exchange row. Input i is cur[in_col[i]] when in_converted[i] is 0, else
 * cur[in_col[i]] * in_factor[i] + in_offset[i]; the outputs are cur[out_offset .. out_offset + n_out). */
typedef struct {
    void *instance;
    real_io set_real;
    real_io get_real;
    do_step step;
    const unsigned int *in_vr;
    const int64_t *in_col;
    const double *in_factor;
    const double *in_offset;
    const uint8_t *in_converted;
    double *in_values;
    int64_t n_in;
    const unsigned int *out_vr;
    int64_t n_out;
    int64_t out_offset;
} Unit;

enum { OP_GET = 0, OP_SET = 1, OP_STEP = 2, OP_RECORD = 3 };

typedef struct {
    int32_t kind;
    int32_t unit;
    double h;
} Op;

/* Everything the loop reads and writes. The fields after "results" are written by sarc_loop_run. */
typedef struct {
    const Unit *units;
    const Op *ops;
    /* phase p's operations are ops[phase_start[p] .. phase_start[p + 1]); divisors[p] its gcd(k, P) */
    const int64_t *phase_start;
    const int64_t *divisors;
    int64_t n_phases;
    int64_t period;
    double *cur;
    int64_t width;
    double t0;
    double h;
    int64_t every;
    /* the record (NULL: none): row k / every is rec[(k / every - rec_base) * width ...] */
    double *rec;
    int64_t rec_base;
    /* the divergence check's own ring (NULL: it reads the record): row k at ring[(k - ring_base) * width] */
    double *ring;
    int64_t ring_base;
    /* every instant's end, CLOCK_MONOTONIC seconds as time.perf_counter (NULL: not kept) */
    double *stamps;
    const volatile int32_t *stop;
    /* results */
    int64_t k_done;
    int32_t failed_op;
    int32_t status;
} Loop;

enum { RAN = 0, STOPPED = 1, FAILED = 2 };

/* fmi2Warning: a status above it is a failed call */
#define FMI2_WARNING 1

int sarc_loop_run(Loop *loop, int64_t k_begin, int64_t k_end);

static int64_t gcd(int64_t a, int64_t b)
{
    while (b != 0) {
        int64_t r = a % b;
        a = b;
        b = r;
    }
    return a;
}

static int64_t phase_of(const Loop *loop, int64_t k)
{
    if (loop->n_phases == 1)
        return 0;
    int64_t g = gcd(k, loop->period), lo = 0, hi = loop->n_phases - 1;
    while (lo < hi) { /* divisors ascending, g one of them */
        int64_t mid = (lo + hi) / 2;
        if (loop->divisors[mid] < g)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

static int set_inputs(const Unit *u, const double *cur)
{
    for (int64_t i = 0; i < u->n_in; i++) {
        double x = cur[u->in_col[i]];
        u->in_values[i] = u->in_converted[i] ? x * u->in_factor[i] + u->in_offset[i] : x;
    }
    return u->set_real(u->instance, u->in_vr, (size_t)u->n_in, u->in_values);
}

int sarc_loop_run(Loop *loop, int64_t k_begin, int64_t k_end)
{
    double *cur = loop->cur;
    size_t row_bytes = (size_t)loop->width * sizeof(double);
    for (int64_t k = k_begin; k < k_end; k++) {
        loop->k_done = k;
        if (*loop->stop)
            return STOPPED;
        double t = loop->t0 + (double)k * loop->h;
        int64_t p = phase_of(loop, k);
        for (int64_t o = loop->phase_start[p]; o < loop->phase_start[p + 1]; o++) {
            const Op *op = &loop->ops[o];
            const Unit *u = op->kind == OP_RECORD ? NULL : &loop->units[op->unit]; /* a record has no unit */
            int status = 0;
            switch (op->kind) {
            case OP_GET:
                status = u->get_real(u->instance, u->out_vr, (size_t)u->n_out, cur + u->out_offset);
                break;
            case OP_SET:
                status = set_inputs(u, cur);
                break;
            case OP_STEP:
                status = u->step(u->instance, t, op->h, 1);
                break;
            default: /* OP_RECORD */
                if (loop->rec != NULL && k % loop->every == 0)
                    memcpy(loop->rec + (k / loop->every - loop->rec_base) * loop->width, cur, row_bytes);
                if (loop->ring != NULL)
                    memcpy(loop->ring + (k - loop->ring_base) * loop->width, cur, row_bytes);
                break;
            }
            if (status > FMI2_WARNING) {
                loop->failed_op = (int32_t)o;
                loop->status = (int32_t)status;
                return FAILED;
            }
        }
        if (loop->stamps != NULL) {
            struct timespec now;
            clock_gettime(CLOCK_MONOTONIC, &now);
            loop->stamps[k] = (double)now.tv_sec + (double)now.tv_nsec * 1e-9;
        }
    }
    loop->k_done = k_end;
    return RAN;
}
