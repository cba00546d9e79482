/*
 * A non-Python libcosim host: runs an .ssp with libcosimc (the C API shipped in libcosimpy's wheel) and
 * prints the last values of the requested real variables. No Python is in the process unless an FMU
 * brings it in, which is what the pythonfmu launcher must do.
 *
 *   cosim_host SSP STEP_NS STOP_NS COMPONENT VR [COMPONENT VR ...]
 * Prints one line "COMPONENT VR VALUE" (%.17g) per variable; exit status 0 on success.
 * The prototypes are those libcosimpy 0.0.6 binds with ctypes (the wheel has no header).
 */
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct cosim_execution_s cosim_execution;
typedef struct cosim_observer_s cosim_observer;
typedef struct {
    char name[1024];
    int index;
} cosim_slave_info;

cosim_execution *cosim_ssp_fixed_step_execution_create(const char *ssp, bool startDefined, int64_t start,
                                                       int64_t step);
cosim_observer *cosim_last_value_observer_create(void);
int cosim_execution_add_observer(cosim_execution *, cosim_observer *);
int cosim_execution_simulate_until(cosim_execution *, int64_t target);
int cosim_execution_get_num_slaves(cosim_execution *);
int cosim_execution_get_slave_infos(cosim_execution *, cosim_slave_info *, size_t);
int cosim_observer_slave_get_real(cosim_observer *, int slave, const uint32_t *vr, size_t n, double *v);
int cosim_observer_destroy(cosim_observer *);
int cosim_execution_destroy(cosim_execution *);
const char *cosim_last_error_message(void);
void cosim_log_set_output_level(int level);

static int fail(const char *what)
{
    fprintf(stderr, "%s: %s\n", what, cosim_last_error_message());
    return 2;
}

int main(int argc, char **argv)
{
    if (argc < 6 || (argc - 4) % 2 != 0) {
        fprintf(stderr, "usage: cosim_host SSP STEP_NS STOP_NS COMPONENT VR...\n");
        return 2;
    }
    cosim_log_set_output_level(3); /* warnings and worse; the default traces every FMI call */
    cosim_execution *ex = cosim_ssp_fixed_step_execution_create(argv[1], true, 0, atoll(argv[2]));
    if (ex == NULL)
        return fail("cosim_ssp_fixed_step_execution_create");
    cosim_observer *obs = cosim_last_value_observer_create();
    if (obs == NULL || cosim_execution_add_observer(ex, obs) != 0)
        return fail("observer");
    if (cosim_execution_simulate_until(ex, atoll(argv[3])) < 0) /* 1 = target reached */
        return fail("cosim_execution_simulate_until");
    int n = cosim_execution_get_num_slaves(ex);
    cosim_slave_info *infos = calloc((size_t)n, sizeof *infos);
    if (cosim_execution_get_slave_infos(ex, infos, (size_t)n) != 0)
        return fail("cosim_execution_get_slave_infos");
    for (int a = 4; a < argc; a += 2) {
        int slave = -1;
        for (int i = 0; i < n; i++)
            if (strcmp(infos[i].name, argv[a]) == 0)
                slave = infos[i].index;
        if (slave < 0) {
            fprintf(stderr, "no component %s\n", argv[a]);
            return 2;
        }
        uint32_t vr = (uint32_t)atol(argv[a + 1]);
        double v;
        if (cosim_observer_slave_get_real(obs, slave, &vr, 1, &v) != 0)
            return fail("cosim_observer_slave_get_real");
        printf("%s %u %.17g\n", argv[a], vr, v);
    }
    free(infos);
    cosim_execution_destroy(ex);
    cosim_observer_destroy(obs);
    return 0;
}
