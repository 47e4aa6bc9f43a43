/* The online skill assessment over a whole recording in one pass (dualtrain_skill.h). */
#include "dualtrain_skill.h"

#include <math.h>

/* Eq. (2) for non-negative features: 1 - |a - b| / (a + b), and 1 when both are zero. */
static double similarity(double a, double b) {
    double total = a + b;
    return total > 0.0 ? 1.0 - fabs(a - b) / total : 1.0;
}

/* One console's filter step for every coordinate, x⁺ = A x + K z (x[d] the 4 scaled states of coordinate d);
 * returns |v|^2 and |j|^2 through v2, j2 (the velocity and jerk rows, Eqs. (3a), (4a)). */
static void step(double (*x)[4], const double *A, const double *K, const double *z, int dims, double *v2,
                 double *j2) {
    int d;
    *v2 = *j2 = 0.0;
    for (d = 0; d < dims; d++) {
        double p = x[d][0], v = x[d][1], a = x[d][2], j = x[d][3];
        x[d][0] = A[0] * p + A[1] * v + A[2] * a + A[3] * j + K[0] * z[d];
        x[d][1] = A[4] * p + A[5] * v + A[6] * a + A[7] * j + K[1] * z[d];
        x[d][2] = A[8] * p + A[9] * v + A[10] * a + A[11] * j + K[2] * z[d];
        x[d][3] = A[12] * p + A[13] * v + A[14] * a + A[15] * j + K[3] * z[d];
        *v2 += x[d][1] * x[d][1];
        *j2 += x[d][3] * x[d][3];
    }
}

static void store(double *out, const double (*x)[4], int dims) { /* (4, dims), row-major */
    int r, d;
    for (r = 0; r < 4; r++)
        for (d = 0; d < dims; d++) out[r * dims + d] = x[d][r];
}

int dt_skill_trace(const double *xe, const double *xt, long n, int dims, long every, const double *A,
                   const double *K, double vel_scale, double jerk_scale, double dt, double *phi, double *dev_sq,
                   double *sums, double *states_e, double *states_t) {
    double se[DT_SKILL_MAX_DIMS][4] = {{0}}, st[DT_SKILL_MAX_DIMS][4] = {{0}};
    double re = 0.0, rt = 0.0, ne = 0.0, nt = 0.0; /* running sums of the norms (times dt: Eqs. (3a), (4a)) */
    long i, k = 0, next = every - 1;
    int d;
    if (dims < 1 || dims > DT_SKILL_MAX_DIMS || n < 1 || every < 1) return -1;
    for (i = 0; i < n; i++) {
        const double *ze = xe + i * dims, *zt = xt + i * dims;
        double dev = 0.0, ve = 0.0, je = 0.0, vt = 0.0, jt = 0.0;
        if (i == 0) { /* the first sample initialises the position */
            for (d = 0; d < dims; d++) se[d][0] = ze[d], st[d][0] = zt[d];
        } else {
            step(se, A, K, ze, dims, &ve, &je); /* x⁺ = (I − K H) F x + K z */
            step(st, A, K, zt, dims, &vt, &jt);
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
            store(states_e + k * 4 * dims, (const double (*)[4])se, dims);
            store(states_t + k * 4 * dims, (const double (*)[4])st, dims);
            k++, next += every;
        }
    }
    return 0;
}
