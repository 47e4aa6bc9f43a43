/* Unit tests of the real-time core from analytical cases; run by the Python suite (tests/test_station_core.py).
 * Exit status 0 when every check passed; each failure is printed with its line. */
#include <fenv.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "dualtrain_rt.h"

#include "check.h"

/* a small deterministic generator (xorshift64*), uniform in [0, 1) */
static unsigned long long rng_state = 88172645463325252ULL;
static double uniform(void) {
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (double)((rng_state * 2685821657736338717ULL) >> 11) / 9007199254740992.0;
}

static void sample(dt_rt_in *in, long long k, const double xe[3], const double xt[3]) {
    memset(in, 0, sizeof *in);
    in->t_expert = in->t_trainee = (double)k * 1e-3;
    memcpy(in->x_expert, xe, sizeof in->x_expert);
    memcpy(in->x_trainee, xt, sizeof in->x_trainee);
}

/* omega = 0 commands X_E, omega = 1 commands X_T (Eq. 1), exactly */
static void test_fusion_end_points(void) {
    dt_rt_core core;
    dt_rt_in in;
    dt_rt_out out;
    double xe[3] = {0.01, -0.02, 0.03}, xt[3] = {0.011, -0.0195, 0.0302};
    long long k;
    dt_rt_core_defaults(&core);
    core.use_guard = 0;
    core.decision_timeout = INFINITY;
    dt_rt_core_reset(&core, 0.0);
    dt_rt_core_decide(&core, 0.0);
    for (k = 0; k < 50; k++) {
        sample(&in, k, xe, xt);
        dt_rt_tick(&core, &in, &out);
        CHECK(out.omega == 0.0);
        CHECK(out.command[0] == xe[0] && out.command[1] == xe[1] && out.command[2] == xe[2]);
    }
    dt_rt_core_reset(&core, 1.0);
    dt_rt_core_decide(&core, 1.0);
    for (k = 0; k < 50; k++) {
        sample(&in, k, xe, xt);
        dt_rt_tick(&core, &in, &out);
        CHECK(out.omega == 1.0);
        CHECK(fabs(out.command[0] - xt[0]) <= 1e-15 && fabs(out.command[1] - xt[1]) <= 1e-15 &&
              fabs(out.command[2] - xt[2]) <= 1e-15);
    }
}

/* the ramp up at a small deviation is the rate limit's straight line: omega_k = k r dt, then the target */
static void test_ramp_closed_form(void) {
    dt_rt_contract c = {0.25, 10.0, 0.15, 0.05, 5e-4, 5};
    dt_rt_authority a = {0.0, 0.0, 0.5, 1.0, 1.0};
    double w[800];
    int k;
    dt_rt_authority_ramp(&a, 800, 1e-3, NULL, &c, w); /* d = 0: the floor, caps far above r dt */
    for (k = 0; k < 800; k++) {
        double want = (k + 1) * 1e-3 < 0.5 ? (k + 1) * 1e-3 : 0.5;
        CHECK(fabs(w[k] - want) <= 1e-12);
    }
    CHECK(a.omega == 0.5 && a.speed == 0.0);
}

/* a decrease keeps |delta omega| |D| <= (v_max - step_max) dt and reaches 0 */
static void test_takeover_is_a_ramp_within_the_contract(void) {
    dt_rt_contract c = {0.25, 10.0, 0.15, 0.05, 5e-4, 5};
    dt_rt_authority a = {0.9, 0.0, 0.0, 1.0, 1.0};
    double d = 0.02, prev = 0.9, prev_step = 0.0;
    int k, n = 0;
    for (k = 0; k < 5000 && !(a.omega == 0.0 && a.speed == 0.0); k++) {
        double w = dt_rt_authority_step(&a, 1e-3, d, &c), step = prev - w;
        CHECK(step >= 0.0 && step * d <= (c.v_max - c.step_max) * 1e-3 * (1 + 1e-12));
        CHECK(fabs(step - prev_step) * d <= 0.5 * c.a_max * 1e-6 * (1 + 1e-12) + 1e-18);
        prev = w;
        prev_step = step;
        n++;
    }
    CHECK(a.omega == 0.0);
    CHECK(n > 100 && n < 1000); /* 0.9 at 2 cm: about 0.9 * 0.02 / 1e-4 = 180 samples plus braking */
}

/* the guard never lets a window's squared deviation exceed M eps^2 (expert reference), whatever omega it is
 * proposed, for trainee paths within the screened bounds */
static void test_guard_never_overspends(void) {
    dt_rt_contract c = {0.25, 10.0, 0.15, 0.05, 5e-4, 5};
    int trial, windows = 0;
    long long cuts = 0;
    for (trial = 0; trial < 40; trial++) {
        dt_rt_guard g;
        int M = 500, k;
        double eps = 0.002, w_prev = 0.0, s_prev = 0.0, D = 0.5e-3 + 4e-3 * uniform(), dir = 1.0, sum = 0.0;
        double xe[3] = {0, 0, 0}, xt[3], xr[3] = {0, 0, 0};
        memset(&g, 0, sizeof g);
        g.memory = 5;
        dt_rt_guard_reset(&g);
        for (k = 0; k < 4 * M; k++) {
            double proposal = uniform() < 0.5 ? 1.0 : uniform(), w, delta;
            /* the deviation grows or shrinks at up to d_rate_max, within step_max per sample */
            if (uniform() < 0.01) dir = -dir;
            D += dir * c.d_rate_max * 1e-3 * uniform();
            if (D < 0.0) D = 0.0;
            xt[0] = xe[0] + D;
            xt[1] = xt[2] = 0.0;
            w = dt_rt_step_authority(w_prev, s_prev, proposal, D, 1e-3, &c, 1.0, &delta);
            w = dt_rt_guard_one(&g, w, xe, xt, xr, k % M, M, eps, 1e-3, &c, w_prev, s_prev);
            CHECK(w >= 0.0 && w <= 1.0);
            s_prev = w - w_prev;
            w_prev = w;
            if (k % M == 0) sum = 0.0;
            sum += w * D * w * D;
            if (k % M == M - 1) {
                CHECK(sum <= M * eps * eps * (1 + 1e-9));
                windows++;
            }
        }
        cuts += g.cuts;
    }
    CHECK(windows == 160);
    CHECK(cuts > 0); /* the guard had to act */
}

/* an unusable expert sample holds the last command and stops; a NaN never reaches the command; no
 * floating-point exception is raised on any input */
static void test_bad_input(void) {
    dt_rt_core core;
    dt_rt_in in;
    dt_rt_out out;
    double xe[3] = {0.01, 0.0, 0.0}, xt[3] = {0.012, 0.0, 0.0}, held[3];
    double bad[4] = {NAN, INFINITY, -INFINITY, 1e300};
    long long k;
    int b;
    dt_rt_core_defaults(&core);
    core.decision_timeout = INFINITY;
    dt_rt_core_reset(&core, 0.0);
    dt_rt_core_decide(&core, 1.0);
    feclearexcept(FE_ALL_EXCEPT);
    for (k = 0; k < 400; k++) {
        double x[3];
        memcpy(x, xt, sizeof x);
        if (k % 7 == 3) x[k % 3] = bad[k % 4];
        sample(&in, k, xe, x);
        if (k % 11 == 5) in.t_trainee = bad[k % 4];
        dt_rt_tick(&core, &in, &out);
        CHECK(isfinite(out.command[0]) && isfinite(out.command[1]) && isfinite(out.command[2]));
        CHECK(out.omega >= 0.0 && out.omega <= 1.0);
        if (k % 7 == 3) CHECK(out.flags & DT_RT_TRAINEE_FALLBACK);
    }
    CHECK(!fetestexcept(FE_INVALID | FE_DIVBYZERO | FE_OVERFLOW));
    memcpy(held, out.command, sizeof held);
    for (b = 0; b < 4; b++) {
        double x[3];
        memcpy(x, xe, sizeof x);
        x[1] = bad[b];
        sample(&in, k++, x, xt);
        dt_rt_tick(&core, &in, &out);
        CHECK(out.flags & DT_RT_STOPPED && out.flags & DT_RT_EXPERT_HOLD);
        CHECK(memcmp(out.command, held, sizeof held) == 0);
    }
    CHECK(!fetestexcept(FE_INVALID | FE_DIVBYZERO | FE_OVERFLOW));
}

/* no decision within the timeout: the target goes to 0 and omega ramps down to the expert alone */
static void test_decision_timeout(void) {
    dt_rt_core core;
    dt_rt_in in;
    dt_rt_out out;
    double xe[3] = {0.0, 0.0, 0.0}, xt[3] = {0.001, 0.0, 0.0};
    long long k;
    int timed_out = 0;
    dt_rt_core_defaults(&core);
    core.window_samples = 200;
    core.rmse_limit = 0.01;
    core.decision_timeout = 0.05;
    dt_rt_core_reset(&core, 0.5);
    dt_rt_core_decide(&core, 0.5);
    for (k = 0; k < 200; k++) { /* window 0 has its decision */
        sample(&in, k, xe, xt);
        dt_rt_tick(&core, &in, &out);
        CHECK(out.omega == 0.5 && !(out.flags & DT_RT_DECISION_TIMEOUT));
    }
    CHECK(out.flags & DT_RT_WINDOW_END);
    for (; k < 400; k++) { /* window 1 never gets one */
        sample(&in, k, xe, xt);
        dt_rt_tick(&core, &in, &out);
        if (out.flags & DT_RT_DECISION_TIMEOUT) {
            timed_out++;
            CHECK(k - 200 == 50);
        }
        if (k - 200 < 50) CHECK(out.omega == 0.5);
    }
    CHECK(timed_out == 1);
    CHECK(out.omega == 0.0);
}

/* the watchdog's rules, one by one */
static void test_watchdog(void) {
    dt_rt_watch_config cfg = {1e-3, 0.005, 0.05, 2.0, {0.12, 0.12, 0.12}};
    dt_rt_console con;
    double x[3] = {0.0, 0.0, 0.0}, info[2];
    memset(&con, 0, sizeof con);
    con.last_t = -INFINITY;
    CHECK(dt_rt_watch_one(&con, &cfg, 0.000, x, 0, info) == DT_RT_OK);
    CHECK(dt_rt_watch_one(&con, &cfg, -0.001, x, 1, info) == DT_RT_OUT_OF_ORDER);
    CHECK(dt_rt_watch_one(&con, &cfg, 0.000, x, 2, info) == DT_RT_OK); /* a repeat, within the timeout */
    CHECK(dt_rt_watch_one(&con, &cfg, 0.000, x, 6, info) == DT_RT_STALE);
    CHECK(dt_rt_watch_one(&con, &cfg, 0.007, x, 7, info) == DT_RT_OK);
    CHECK(dt_rt_watch_one(&con, &cfg, 0.107, x, 8, info) == DT_RT_TIME_JUMP);
    x[0] = 0.5;
    CHECK(dt_rt_watch_one(&con, &cfg, 0.108, x, 9, info) == DT_RT_OUTSIDE);
    x[0] = 0.03; /* 3 cm in 3 ms from the last accepted position: 10 m/s */
    CHECK(dt_rt_watch_one(&con, &cfg, 0.109, x, 10, info) == DT_RT_POSITION_JUMP);
    x[0] = 0.001; /* 1 mm in 4 ms: fine */
    CHECK(dt_rt_watch_one(&con, &cfg, 0.110, x, 11, info) == DT_RT_OK);
    x[1] = NAN;
    CHECK(dt_rt_watch_one(&con, &cfg, 0.111, x, 12, info) == DT_RT_NONFINITE);
}

/* the block's helpers: rows filled from columns tick as rows written one by one do; the errors and steps read
 * back are the rows' own */
static void test_block_helpers(void) {
    enum { N = 64 };
    static dt_rt_core a, b;
    static dt_rt_in rows[N], filled[N];
    static dt_rt_out out_a[N], out_b[N];
    double te[N], tt[N], xe[3 * N], xt[3 * N], xd[3 * N], ref[3 * N], sq[N], steps[N - 1];
    int j, k, same = 1;
    for (j = 0; j < N; j++) {
        te[j] = tt[j] = (double)j * 1e-3;
        for (k = 0; k < 3; k++) {
            xe[3 * j + k] = 0.01 * sin(0.05 * j + k);
            xt[3 * j + k] = xe[3 * j + k] + 0.002 * (uniform() - 0.5);
            xd[3 * j + k] = 0.5 + 0.01 * (double)(3 * j + k); /* a reference of its own */
        }
        sample(&rows[j], j, &xe[3 * j], &xt[3 * j]);
        rows[j].x_reference[0] = rows[j].x_reference[1] = rows[j].x_reference[2] = -1.0; /* kept without one */
        filled[j] = rows[j];
        memset(filled[j].x_expert, 0, sizeof filled[j].x_expert);
        memset(filled[j].x_trainee, 0, sizeof filled[j].x_trainee);
    }
    dt_rt_fill_in(N, te, xe, tt, xt, NULL, filled);
    CHECK(memcmp(rows, filled, sizeof rows) == 0);
    dt_rt_core_defaults(&a);
    dt_rt_core_defaults(&b);
    a.decision_timeout = b.decision_timeout = INFINITY;
    dt_rt_core_decide(&a, 0.6);
    dt_rt_core_decide(&b, 0.6);
    CHECK(dt_rt_tick_rows(&a, N, filled, out_a) == N);
    for (j = 0; j < N; j++) {
        dt_rt_tick(&b, &rows[j], &out_b[j]);
        dt_rt_core_idle(&b);
    }
    CHECK(memcmp(out_a, out_b, sizeof out_a) == 0);
    for (j = 0; j < 3 * N; j++) ref[j] = xe[j] + 1e-4 * uniform();
    dt_rt_rows_errors(N, out_a, ref, sq, steps);
    for (j = 0; j < N; j++) {
        double d0 = out_a[j].command[0] - ref[3 * j], d1 = out_a[j].command[1] - ref[3 * j + 1],
               d2 = out_a[j].command[2] - ref[3 * j + 2];
        same &= fabs(sq[j] - (d0 * d0 + d1 * d1 + d2 * d2)) <= 1e-15 * sq[j] + 1e-300;
        if (j + 1 < N) same &= steps[j] == fabs(out_a[j + 1].omega - out_a[j].omega);
    }
    CHECK(same);
    dt_rt_fill_in(N, te, xe, tt, xt, xd, filled);
    for (j = 0; j < N; j++) {
        memcpy(rows[j].x_reference, &xd[3 * j], sizeof rows[j].x_reference);
    }
    CHECK(memcmp(rows, filled, sizeof rows) == 0); /* with a reference, its rows too */
}

int main(void) {
    test_fusion_end_points();
    test_ramp_closed_form();
    test_takeover_is_a_ramp_within_the_contract();
    test_guard_never_overspends();
    test_bad_input();
    test_decision_timeout();
    test_watchdog();
    test_block_helpers();
    printf("dualtrain_rt core tests: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
