/* Unit tests of the trainee signals' C pass (dualtrain_signal.h) from analytical cases; run by the Python suite
 * (tests/test_operators.py), plainly and under the sanitizers.  Its equality to the numpy and scipy forms, to
 * the bit, is held there. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "dualtrain_signal.h"

#include "check.h"

/* rows of constant norm c: every pass's moving mean is of a constant, so the gain is 1/c and x·gain unit */
static void test_constant_norm_is_scaled_to_one(long n, long window, double c) {
    double *x = malloc(sizeof(double) * 3 * (size_t)n), *g = malloc(sizeof(double) * (size_t)n),
           *w = malloc(sizeof(double) * 2 * (size_t)n);
    long i;
    int ok = 1;
    for (i = 0; i < n; i++) {
        double a = 0.3 * (double)i;
        x[3 * i] = c * cos(a) * 0.6;
        x[3 * i + 1] = c * sin(a) * 0.6;
        x[3 * i + 2] = c * 0.8;
    }
    CHECK(dt_sig_equalizing_gain(n, 3, x, window, g, w) == 0);
    for (i = 0; i < n; i++) ok &= fabs(g[i] * c - 1.0) < 1e-12;
    CHECK(ok);
    free(x);
    free(g);
    free(w);
}

/* a window of 1 or 2 samples averages over one: the gain is each row's own inverse norm */
static void test_short_windows_invert_each_row(void) {
    double x[3 * 5] = {3, 0, 4, 0, 2, 0, 1, 1, 1, 0, 0, 5, 6, 8, 0}, g[5], w[10];
    double norm[5] = {5, 2, sqrt(3.0), 5, 10};
    long window, i;
    for (window = 1; window <= 3; window++) {
        int ok = 1;
        CHECK(dt_sig_equalizing_gain(5, 3, x, window, g, w) == 0);
        for (i = 0; i < 5; i++) ok &= fabs(g[i] * norm[i] - 1.0) < 1e-12;
        CHECK(ok);
    }
}

/* mixing: c·a + s·b exactly, without a window; a window longer than the signal; and the refusals */
static void test_mix_and_refusals(void) {
    double a[6] = {1, 2, 3, 4, 5, 6}, b[6] = {6, 5, 4, 3, 2, 1}, x[6], g[2] = {-7, -7}, w[4];
    long i;
    int ok = 1;
    CHECK(dt_sig_mix(2, a, b, 0.6, 0.8, 0, x, g, w) == 0);
    for (i = 0; i < 6; i++) ok &= x[i] == a[i] * 0.6 + b[i] * 0.8;
    CHECK(ok && g[0] == -7 && g[1] == -7); /* no window: the gain is not written */
    CHECK(dt_sig_mix(2, a, b, 0.6, 0.8, 1000, x, g, w) == 0);
    CHECK(isfinite(g[0]) && g[0] > 0 && isfinite(g[1]) && g[1] > 0);
    CHECK(dt_sig_mix(0, a, b, 0.6, 0.8, 10, x, g, w) == -1);
    CHECK(dt_sig_mix(2, a, b, 0.6, 0.8, -1, x, g, w) == -1);
    CHECK(dt_sig_equalizing_gain(2, 4, a, 10, g, w) == -1);
    CHECK(dt_sig_equalizing_gain(2, 3, a, 0, g, w) == -1);
    CHECK(dt_sig_equalizing_gain(1, 1, a, 1000, g, w) == 0 && fabs(g[0] - 1.0) < 1e-15);
}

int main(void) {
    long sizes[] = {1, 2, 3, 7, 100, 1000, 4097}, windows[] = {1, 2, 4, 9, 100, 1000, 5000};
    unsigned i, j;
    for (i = 0; i < sizeof sizes / sizeof *sizes; i++)
        for (j = 0; j < sizeof windows / sizeof *windows; j++) test_constant_norm_is_scaled_to_one(sizes[i], windows[j], 0.02);
    test_short_windows_invert_each_row();
    test_mix_and_refusals();
    printf("dualtrain_signal tests: %d checks, %d failed\n", checks, failures);
    return failures ? 1 : 0;
}
