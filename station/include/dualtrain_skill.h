/* The online skill assessment over a whole recording (the paper's Eqs. (2)-(5)), in one pass.
 *
 * Offline arithmetic, not the station's: a training environment replays a drawn trainee's consoles and needs
 * the skill Φ_Δ after every sample, and the filters' state at every window's end, before the episode starts
 * (shared_control.skill.OnlineSkillAssessor.trace).  Both consoles run the steady constant-jerk Kalman filter
 * x⁺ = A x + K z on scaled states (estimation.kalman.KinematicKF, steady mode); the first sample initialises
 * the position (x = [z, 0, 0, 0]).  Held equal to the Python filter by tests/test_skill.py. */
#ifndef DUALTRAIN_SKILL_H
#define DUALTRAIN_SKILL_H

#ifdef __cplusplus
extern "C" {
#endif

#define DT_SKILL_MAX_DIMS 8

/* xe, xt: (n, dims) positions (m), finite; A (4x4, row-major) and K (4) the steady filter on scaled states;
 * vel_scale and jerk_scale turn a scaled velocity and jerk into m/s and m/s^3; dt the sample period.
 * Writes phi (n): Φ_Δ after each sample; dev_sq (n): |X_T - X_E|^2; and after every `every` samples
 * (n / every of them) sums (4 each: ρ_E, ρ_T, ν_E, ν_T) and the scaled states (4 x dims each) of both
 * filters.  Returns 0, or -1 for dims outside [1, DT_SKILL_MAX_DIMS], n < 1 or every < 1. */
int dt_skill_trace(const double *xe, const double *xt, long n, int dims, long every, const double *A,
                   const double *K, double vel_scale, double jerk_scale, double dt, double *phi, double *dev_sq,
                   double *sums, double *states_e, double *states_t);

/* dt_skill_trace compiled for a chosen target: avx 0 the build's own, 1 AVX (-2 where the CPU lacks it), any
 * other value the widest this CPU runs (dt_skill_trace's, with -1).  Every choice gives the same bits (the tests hold them equal). */
int dt_skill_trace_at(int avx, const double *xe, const double *xt, long n, int dims, long every, const double *A,
                      const double *K, double vel_scale, double jerk_scale, double dt, double *phi, double *dev_sq,
                      double *sums, double *states_e, double *states_t);

#ifdef __cplusplus
}
#endif

#endif
