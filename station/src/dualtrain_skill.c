/* The online skill assessment over a whole recording in one pass (dualtrain_skill.h). */
#include "dualtrain_skill.h"

#include <math.h>


/* A filter's four scaled states (position, velocity, acceleration, jerk) of one coordinate as one vector (a GCC
 * vector: one AVX register, two SSE2 ones, or four scalars where the target has neither).  Each lane computes
 * its row of x⁺ = A x + K z with the products summed in the row's order, so the vector step gives the bits of
 * the row-by-row one (the build keeps products and sums apart: -ffp-contract=off). */
typedef double v4 __attribute__((vector_size(4 * sizeof(double))));

/* The pass is compiled twice on x86-64 (for the build's target, and for AVX, taken where the CPU has it); the
 * helpers are inlined into each, so that each is compiled for its target.  Both give the same bits. */
#define INLINE static inline __attribute__((always_inline))

/* Eq. (2) for non-negative features: 1 - |a - b| / (a + b), and 1 when both are zero. */
static double similarity(double a, double b) {
    double total = a + b;
    return total > 0.0 ? 1.0 - fabs(a - b) / total : 1.0;
}

/* One console's filter step for every coordinate, x⁺ = A x + K z, with Ac[c] the column c of A and Kv = K;
 * returns |v|^2 and |j|^2 through v2, j2 (the velocity and jerk rows, Eqs. (3a), (4a)). */
INLINE void step(v4 *x, const v4 Ac[4], v4 Kv, const double *z, int dims, double *v2, double *j2) {
    int d;
    *v2 = *j2 = 0.0;
    for (d = 0; d < dims; d++) {
        const v4 s = x[d];
        x[d] = Ac[0] * s[0] + Ac[1] * s[1] + Ac[2] * s[2] + Ac[3] * s[3] + Kv * z[d];
        *v2 += x[d][1] * x[d][1];
        *j2 += x[d][3] * x[d][3];
    }
}

INLINE void store(double *out, const v4 *x, int dims) { /* (4, dims), row-major */
    int r, d;
    for (r = 0; r < 4; r++)
        for (d = 0; d < dims; d++) out[r * dims + d] = x[d][r];
}

INLINE int trace(const double *xe, const double *xt, long n, int dims, long every, const double *A, const double *K,
                 double vel_scale, double jerk_scale, double dt, double *phi, double *dev_sq, double *sums,
                 double *states_e, double *states_t) {
    v4 se[DT_SKILL_MAX_DIMS], st[DT_SKILL_MAX_DIMS], Ac[4], Kv;
    double re = 0.0, rt = 0.0, ne = 0.0, nt = 0.0; /* running sums of the norms (times dt: Eqs. (3a), (4a)) */
    long i, k = 0, next = every - 1;
    int d, r;
    if (dims < 1 || dims > DT_SKILL_MAX_DIMS || n < 1 || every < 1) return -1;
    for (r = 0; r < 4; r++) {
        for (d = 0; d < 4; d++) Ac[d][r] = A[r * 4 + d];
        Kv[r] = K[r];
    }
    for (d = 0; d < DT_SKILL_MAX_DIMS; d++) se[d] = st[d] = (v4){0.0, 0.0, 0.0, 0.0};
    for (i = 0; i < n; i++) {
        const double *ze = xe + i * dims, *zt = xt + i * dims;
        double dev = 0.0, ve = 0.0, je = 0.0, vt = 0.0, jt = 0.0;
        if (i == 0) { /* the first sample initialises the position */
            for (d = 0; d < dims; d++) se[d][0] = ze[d], st[d][0] = zt[d];
        } else {
            step(se, Ac, Kv, ze, dims, &ve, &je); /* x⁺ = (I − K H) F x + K z */
            step(st, Ac, Kv, zt, dims, &vt, &jt);
        }
        re += sqrt(ve) * vel_scale; /* Eq. (3a), running */
        rt += sqrt(vt) * vel_scale;
        ne += sqrt(je) * jerk_scale; /* Eq. (4a), running */
        nt += sqrt(jt) * jerk_scale;
        phi[i] = similarity(re * dt, rt * dt) * similarity(ne * dt, nt * dt); /* Eq. (5) */
        for (d = 0; d < dims; d++) dev += (zt[d] - ze[d]) * (zt[d] - ze[d]);
        dev_sq[i] = dev;
        if (i == next) {
            sums[4 * k] = re * dt, sums[4 * k + 1] = rt * dt, sums[4 * k + 2] = ne * dt, sums[4 * k + 3] = nt * dt;
            store(states_e + k * 4 * dims, se, dims);
            store(states_t + k * 4 * dims, st, dims);
            k++, next += every;
        }
    }
    return 0;
}

#define TRACE_ARGS                                                                                                  \
    const double *xe, const double *xt, long n, int dims, long every, const double *A, const double *K,            \
        double vel_scale, double jerk_scale, double dt, double *phi, double *dev_sq, double *sums, double *states_e, \
        double *states_t
#define TRACE_CALL xe, xt, n, dims, every, A, K, vel_scale, jerk_scale, dt, phi, dev_sq, sums, states_e, states_t

#if defined(__x86_64__) && defined(__GNUC__)
#define DT_SKILL_AVX 1
__attribute__((target("avx"))) static int trace_avx(TRACE_ARGS) { return trace(TRACE_CALL); }
#else
#define DT_SKILL_AVX 0
#endif

int dt_skill_trace_at(int avx, TRACE_ARGS) {
#if DT_SKILL_AVX
    const int has = __builtin_cpu_supports("avx") != 0;
#else
    const int has = 0;
#endif
    if (avx == 1 && !has) return -2;
#if DT_SKILL_AVX
    if (has && avx != 0) return trace_avx(TRACE_CALL);
#endif
    return trace(TRACE_CALL);
}

int dt_skill_trace(TRACE_ARGS) { return dt_skill_trace_at(-1, TRACE_CALL); }
