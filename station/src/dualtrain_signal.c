/* Shaping of the synthetic trainees' deviation signals (dualtrain_signal.h). */
#include "dualtrain_signal.h"

#include <math.h>
#ifdef __SSE2__
#include <emmintrin.h>
#endif

/* out[i] = the mean of in[i - size/2 ... i - size/2 + size - 1], the ends extended by the edge values (scipy's
 * mode "nearest"): the first window summed in order, then a running sum, the sample entering added after the
 * one leaving is taken from it. */
/* in[enter] - in[leave], each index clamped into the signal (the edge values extend it) */
static double clamped_step(long n, const double *in, long enter, long leave) {
    return in[enter >= n ? n - 1 : enter] - in[leave < 0 ? 0 : leave];
}

static void moving_mean(long n, const double *in, long size, double *out) {
    long head = size / 2, i, lo, hi;
    double sum = 0.0, w = (double)size;
    for (i = 0; i < size; i++) {
        long j = i - head;
        sum += in[j < 0 ? 0 : (j >= n ? n - 1 : j)];
    }
    out[0] = sum / w;
    /* the sample entering is in[i - head + size - 1] and the one leaving in[i - head - 1]: both inside the
     * signal for lo <= i < hi, so the middle runs without clamping */
    lo = head + 1;
    hi = n - size + head + 1;
    if (lo < 1) lo = 1;
    if (hi > n) hi = n;
    for (i = 1; i < n && i < lo; i++) out[i] = (sum += clamped_step(n, in, i - head + size - 1, i - head - 1)) / w;
    for (; i < hi; i++) {
        sum += in[i - head + size - 1] - in[i - head - 1];
        out[i] = sum / w;
    }
    for (; i < n; i++) out[i] = (sum += clamped_step(n, in, i - head + size - 1, i - head - 1)) / w;
}

/* v -> 1 / sqrt(max(v, 1e-300)); a NaN stays NaN (it compares false; maxpd returns its second operand, v, when
 * either is NaN), as numpy's maximum propagates it.  Two lanes at a time where SSE2 is there: sqrt and division
 * are correctly rounded either way, so the bits are the same. */
static void inverse_rms(long n, double *v) {
    long i = 0;
#ifdef __SSE2__
    const __m128d floor = _mm_set1_pd(1e-300), one = _mm_set1_pd(1.0);
    for (; i + 1 < n; i += 2) {
        __m128d m = _mm_max_pd(floor, _mm_loadu_pd(v + i));
        _mm_storeu_pd(v + i, _mm_div_pd(one, _mm_sqrt_pd(m)));
    }
#endif
    for (; i < n; i++) {
        double m = v[i] < 1e-300 ? 1e-300 : v[i];
        v[i] = 1.0 / sqrt(m);
    }
}

static void equalize(long n, int dims, const double *x, long window, double *gain, double *q, double *ms) {
    long half = window / 2 > 1 ? window / 2 : 1, quarter = window / 4 > 1 ? window / 4 : 1, i;
    for (i = 0; i < n; i++) { /* |x_i|^2 in numpy einsum's order: (x0² + x2²) + x1² for three coordinates */
        const double *r = x + (long)dims * i;
        q[i] = dims == 1 ? r[0] * r[0] : dims == 2 ? r[0] * r[0] + r[1] * r[1] : (r[0] * r[0] + r[2] * r[2]) + r[1] * r[1];
    }
    moving_mean(n, q, half, ms); /* the first pass, at gain 1 */
    inverse_rms(n, ms);
    moving_mean(n, ms, quarter, gain);
    for (i = 0; i < n; i++) q[i] = (gain[i] * gain[i]) * q[i]; /* the second, on the signal the first scaled */
    moving_mean(n, q, half, ms);
    inverse_rms(n, ms);
    moving_mean(n, ms, quarter, q);
    for (i = 0; i < n; i++) gain[i] = gain[i] * q[i];
}

int dt_sig_equalizing_gain(long n, int dims, const double *x, long window, double *gain, double *scratch) {
    if (n < 1 || dims < 1 || dims > 3 || window < 1) return -1;
    equalize(n, dims, x, window, gain, scratch, scratch + n);
    return 0;
}

int dt_sig_mix(long n, const double *a, const double *b, double c, double s, long window, double *x,
               double *gain, double *scratch) {
    long i;
    if (n < 1 || window < 0) return -1;
    for (i = 0; i < 3 * n; i++) x[i] = a[i] * c + b[i] * s;
    if (window == 0) return 0;
    equalize(n, 3, x, window, gain, scratch, scratch + n);
    for (i = 0; i < n; i++) {
        double *r = x + 3 * i;
        r[0] *= gain[i];
        r[1] *= gain[i];
        r[2] *= gain[i];
    }
    return 0;
}
