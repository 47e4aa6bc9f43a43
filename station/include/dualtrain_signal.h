/* Shaping of the synthetic trainees' deviation signals: the equalizing gain and the mix of two shapes.
 *
 * Offline arithmetic, not the station's: drawing a trainee from the population mixes its two deviation
 * shapes at a drawn roughness and equalizes the mix's RMS from window to window
 * (shared_control.operators.mix_deviations, equalizing_gain) before each training episode.  The numpy forms
 * there are the references; tests/test_operators.py holds these equal to them to the bit: each row's squared
 * norm is summed in numpy's einsum order (for three coordinates (x0² + x2²) + x1²), and the moving average is scipy.ndimage's
 * uniform_filter1d (mode "nearest"): a running sum, each output that sum over the window size. */
#ifndef DUALTRAIN_SIGNAL_H
#define DUALTRAIN_SIGNAL_H

#ifdef __cplusplus
extern "C" {
#endif

/* The equalizing gain (n) of the rows x (n, dims), dims 1 to 3: two passes of the inverse of the centred RMS
 * over max(window / 2, 1) samples, smoothed over max(window / 4, 1).  scratch: 2n doubles.  Returns 0, or -1
 * for n < 1, dims outside [1, 3] or window < 1. */
int dt_sig_equalizing_gain(long n, int dims, const double *x, long window, double *gain, double *scratch);

/* x = (c·a + s·b) · gain, the rows (n, 3) of the shapes a and b mixed (c = cos θ, s = sin θ) and, when
 * window >= 1, equalized (gain: n doubles written, scratch: 2n); window 0 mixes only (gain is not written).
 * Returns 0, or -1 for n < 1 or window < 0. */
int dt_sig_mix(long n, const double *a, const double *b, double c, double s, long window, double *x,
               double *gain, double *scratch);

#ifdef __cplusplus
}
#endif

#endif
