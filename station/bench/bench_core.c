/* Times dt_rt_tick, the station's whole per-sample core, over N ticks of a synthetic 1 kHz session.
 *
 * Each tick is timed on CLOCK_MONOTONIC (wall) and CLOCK_THREAD_CPUTIME_ID (this thread's CPU time,
 * which a preemption of the machine does not inflate); the clocks' own cost is measured the same
 * way around an empty body and reported beside.  Prints one JSON object.
 *
 * Also times sealing a full telemetry datagram (10 samples, HMAC-SHA256 of 1 000 bytes), the station's
 * per-batch cost outside the tick.
 *
 * Build and run (bench/bench_realtime.py does):
 *   gcc -std=c99 -O2 -Istation/include station/src/dualtrain_rt.c station/src/dualtrain_proto.c \
 *       station/bench/bench_core.c -lm -o bench_core
 *   ./bench_core [N] [FILTER]   (FILTER 0: without the filter's re-projection inside the window)
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "dualtrain_proto.h"
#include "dualtrain_rt.h"

static double ns(const struct timespec *a, const struct timespec *b) {
    return (double)(b->tv_sec - a->tv_sec) * 1e9 + (double)(b->tv_nsec - a->tv_nsec);
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double quantile(double *v, long n, double q) { return v[(long)floor(q * (double)(n - 1))]; }

/* A tick whose least of 3 back-to-back timings is still long is kept (state and input) and timed again at the
 * end of the run: a disturbance of the machine (an interrupt, the host's work) lasts tens of µs and can cover
 * three back-to-back runs, but not runs seconds apart.  Its own cost is the least of all its timings. */
#define RETIME_MAX 4096
#define RETIME_ABOVE_NS 3000.0
typedef struct {
    long k;
    dt_rt_core state;
    dt_rt_in in;
} retime_t;
static retime_t retime[RETIME_MAX];

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 1000000L, k;
    double *wall = malloc(sizeof(double) * (size_t)n), *cpu = malloc(sizeof(double) * (size_t)n);
    double *own = malloc(sizeof(double) * (size_t)n), max_own = 0.0, *idle = malloc(sizeof(double) * (size_t)n);
    long n_idle = 0;
    dt_rt_core saved;
    dt_rt_out spare;
    int r;
    long n_retime = 0, retimed = 0;
    double overhead_wall = 1e300, overhead_cpu = 1e300, max_cpu = 0.0, omega_sum = 0.0, seal_us = 0.0;
    long fallbacks = 0, guard = 0;
    struct timespec w0, w1, c0, c1;
    dt_rt_core core;
    dt_rt_in in;
    dt_rt_out out;
    if (!wall || !cpu || !own || !idle || n < 100) return 2;
    memset(wall, 0, sizeof(double) * (size_t)n); /* touch every page now, not inside a timed tick */
    memset(cpu, 0, sizeof(double) * (size_t)n);
    memset(own, 0, sizeof(double) * (size_t)n);
    dt_rt_core_defaults(&core);
    core.rmse_limit = 0.002;
    core.decision_timeout = 0.5;
    core.use_filter = argc > 2 ? atoi(argv[2]) : 1; /* the filter's re-projection inside the window, as a station */
    dt_rt_core_reset(&core, 0.0);
    memset(&in, 0, sizeof in);
    for (k = 0; k < 1000; k++) { /* the clocks' own cost */
        clock_gettime(CLOCK_MONOTONIC, &w0);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
        clock_gettime(CLOCK_MONOTONIC, &w1);
        if (ns(&w0, &w1) < overhead_wall) overhead_wall = ns(&w0, &w1);
        if (ns(&c0, &c1) < overhead_cpu) overhead_cpu = ns(&c0, &c1);
    }
    for (k = 0; k < n; k++) {
        double t = (double)k * 1e-3, s = 0.3 * t;
        if (k % 1000 == 0) dt_rt_core_decide(&core, 0.5 + 0.5 * sin(0.1 * t)); /* a decision per window */
        in.t_expert = in.t_trainee = t;
        in.x_expert[0] = 0.05 * sin(s);
        in.x_expert[1] = 0.05 * cos(s);
        in.x_expert[2] = 0.01 * sin(2.0 * s);
        in.x_trainee[0] = in.x_expert[0] + 0.003 * sin(0.7 * t);
        in.x_trainee[1] = in.x_expert[1] + 0.002 * cos(1.3 * t);
        in.x_trainee[2] = (k % 997 == 0) ? NAN : in.x_expert[2]; /* a lost sample now and then */
        saved = core;
        clock_gettime(CLOCK_MONOTONIC, &w0);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
        dt_rt_tick(&core, &in, &out);
        clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
        clock_gettime(CLOCK_MONOTONIC, &w1);
        wall[k] = ns(&w0, &w1);
        cpu[k] = ns(&c0, &c1);
        if (cpu[k] > max_cpu) max_cpu = cpu[k];
        own[k] = cpu[k];
        for (r = 0; r < 2; r++) { /* the same tick again from the same state: its own cost is the least of 3 */
            dt_rt_core again = saved;
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
            dt_rt_tick(&again, &in, &spare);
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
            if (ns(&c0, &c1) < own[k]) own[k] = ns(&c0, &c1);
        }
        if (own[k] > RETIME_ABOVE_NS && n_retime < RETIME_MAX) {
            retime[n_retime].k = k;
            retime[n_retime].state = saved;
            retime[n_retime].in = in;
            n_retime++;
        }
        if (core.use_filter && core.filter.due) { /* the period's idle work after the command went out (the
                                                   * filter's next re-projection), timed apart */
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
            dt_rt_core_idle(&core);
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
            idle[n_idle++] = ns(&c0, &c1);
        }
        omega_sum += out.omega;
        fallbacks += (out.flags & DT_RT_TRAINEE_FALLBACK) != 0;
        guard += (out.flags & DT_RT_GUARD) != 0;
        if (out.flags & DT_RT_STOPPED) {
            fprintf(stderr, "the core stopped at tick %ld\n", k);
            return 1;
        }
    }
    for (k = 0; k < n_retime; k++) { /* the long ones again, seconds later */
        for (r = 0; r < 5; r++) {
            dt_rt_core again = retime[k].state;
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
            dt_rt_tick(&again, &retime[k].in, &spare);
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
            if (ns(&c0, &c1) < own[retime[k].k]) own[retime[k].k] = ns(&c0, &c1);
        }
        retimed++;
    }
    for (k = 0; k < n; k++)
        if (own[k] > max_own) max_own = own[k];
    { /* sealing a full telemetry datagram: the median of 2000, each timed on the CPU clock */
        static uint8_t key[32], payload[16 + 10 * DT_PROTO_SAMPLE_BYTES], dgram[DT_PROTO_MAX_DATAGRAM];
        static double seal_ns[2000];
        uint32_t np = dt_proto_payload_bytes(DT_PROTO_TELEMETRY, 10);
        for (k = 0; k < (long)sizeof payload; k++) payload[k] = (uint8_t)k;
        for (k = 0; k < 2000; k++) {
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c0);
            if (!dt_proto_seal(dgram, sizeof dgram, DT_PROTO_TELEMETRY, 1, (uint64_t)k + 1, payload, np, key)) return 1;
            clock_gettime(CLOCK_THREAD_CPUTIME_ID, &c1);
            seal_ns[k] = ns(&c0, &c1);
        }
        qsort(seal_ns, 2000, sizeof(double), cmp);
        seal_us = quantile(seal_ns, 2000, 0.5) / 1e3;
    }
    qsort(wall, (size_t)n, sizeof(double), cmp);
    qsort(cpu, (size_t)n, sizeof(double), cmp);
    qsort(own, (size_t)n, sizeof(double), cmp);
    qsort(idle, (size_t)n_idle, sizeof(double), cmp);
    printf("{\"ticks\": %ld, \"wall_p50_us\": %.4f, \"wall_p99_us\": %.4f, \"wall_max_us\": %.3f, "
           "\"cpu_p50_us\": %.4f, \"cpu_p99_us\": %.4f, \"cpu_max_us\": %.3f, \"clock_overhead_wall_us\": %.4f, "
           "\"clock_overhead_cpu_us\": %.4f, \"mean_omega\": %.4f, \"fallbacks\": %ld, \"guard_samples\": %ld, "
           "\"seal_telemetry_us\": %.3f, \"own_p50_us\": %.4f, \"own_p99_us\": %.4f, \"own_max_us\": %.3f, \"retimed\": %ld, "
           "\"filter\": %d, \"reprojections\": %ld, \"reproject_p50_us\": %.3f, \"reproject_p99_us\": %.3f, "
           "\"reproject_max_us\": %.3f}\n",
           n, quantile(wall, n, 0.5) / 1e3, quantile(wall, n, 0.99) / 1e3, wall[n - 1] / 1e3,
           quantile(cpu, n, 0.5) / 1e3, quantile(cpu, n, 0.99) / 1e3, max_cpu / 1e3, overhead_wall / 1e3,
           overhead_cpu / 1e3, omega_sum / (double)n, fallbacks, guard, seal_us, quantile(own, n, 0.5) / 1e3,
           quantile(own, n, 0.99) / 1e3, max_own / 1e3, retimed, core.use_filter, n_idle,
           n_idle ? quantile(idle, n_idle, 0.5) / 1e3 : 0.0, n_idle ? quantile(idle, n_idle, 0.99) / 1e3 : 0.0,
           n_idle ? idle[n_idle - 1] / 1e3 : 0.0);
    free(wall);
    free(cpu);
    free(own);
    free(idle);
    return 0;
}
