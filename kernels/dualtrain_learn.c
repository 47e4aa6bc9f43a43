/* dualtrain's fused DDPG learning step (see dualtrain_learn.h).
 *
 * Both networks are z = W0 x + b0, h = max(z, 0), out = w1 . h + b1, so one transition's gradients are a few
 * passes over the hidden layer:
 *   dL/dw1 = g h,  dL/db1 = g,  dL/dh = g w1,  gh = (g w1) [h > 0],  dL/dW0 = gh x^T,  dL/db0 = gh,
 *   dL/dx = W0^T gh
 * with g = dL/dout.  The step runs the minibatch transition by transition with every loop over the hidden units in
 * blocks of eight (explicit vectors: dualtrain_learn_lanes.inc), each first-layer weight read from a transposed
 * copy (unit-contiguous per input), and sums its gradients in a fixed order: the same inputs give the same bits. */
#include "dualtrain_learn.h"

#include <math.h>
#include <string.h>

#define BLK 8

/* Vectors of VW floats (GCC's and Clang's vector extension), read and written through unaligned, aliasing pointers
 * and never passed by value: four lanes for any target (one SSE register on x86-64, one NEON register on arm64)
 * and, on x86-64 CPUs with AVX, eight (one AVX register), chosen at run time (dt_learn_update).  Both widths do
 * the same arithmetic lane by lane and sum their lanes in the same order, so they give the same bits. */
typedef float v4 __attribute__((vector_size(16)));
typedef int v4i __attribute__((vector_size(16)));
typedef float v4u __attribute__((vector_size(16), aligned(4), may_alias));
#define AT4(p) (*(v4u *)(p))
#define SPLAT4(x) ((v4){(x), (x), (x), (x)})

size_t dt_learn_actor_floats(const dt_learn_config *c) {
    return (size_t)c->hidden * (size_t)c->obs_dim + 2u * (size_t)c->hidden + 1u;
}

size_t dt_learn_critic_floats(const dt_learn_config *c) {
    return (size_t)c->hidden * (size_t)(c->obs_dim + 1) + 2u * (size_t)c->hidden + 1u;
}

size_t dt_learn_work_floats(const dt_learn_config *c) {
    size_t H = (size_t)c->hidden, n = (size_t)c->obs_dim;
    /* the two gradient blocks, four transposed first layers, two transposed first-layer gradients, three
     * hidden vectors */
    return dt_learn_actor_floats(c) + dt_learn_critic_floats(c) + 3u * n * H + 3u * (n + 1u) * H + 3u * H;
}

int dt_learn_check(const dt_learn_config *c) {
    if (!(c->obs_dim >= 1 && c->obs_dim <= DT_LEARN_MAX_OBS)) return -1;
    if (!(c->hidden >= 1 && c->hidden <= DT_LEARN_MAX_HIDDEN)) return -2;
    if (!(c->batch >= 1)) return -3;
    if (!(isfinite(c->gamma) && isfinite(c->tau) && isfinite(c->critic_lr) && isfinite(c->actor_lr)))
        return -4;
    if (!(c->beta1 >= 0.0 && c->beta1 < 1.0 && c->beta2 >= 0.0 && c->beta2 < 1.0 && c->adam_eps > 0.0))
        return -5;
    if (!(c->lanes == 0 || c->lanes == 4 || c->lanes == 8)) return -7;
    if (dt_learn_lanes(c) == 0) return -8;
    return 0;
}

/* W0T[k H + i] = W0[i nin + k] */
static void transpose(const float *restrict W0, int H, int nin, float *restrict W0T) {
    int i, k;
    for (i = 0; i < H; i++)
        for (k = 0; k < nin; k++) W0T[k * H + i] = W0[i * nin + k];
}

static float sum8(const float acc[BLK]) {
    return ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7]));
}

static float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

/* grad's first layer from its transposed accumulator */
static void untranspose(const float *restrict dW0T, int H, int nin, float *restrict grad) {
    int i, k;
    for (i = 0; i < H; i++)
        for (k = 0; k < nin; k++) grad[i * nin + k] = dW0T[k * H + i];
}

/* Adam's t-th step: m <- m + (1 - b1)(g - m), v <- b2 v + (1 - b2) g^2, p <- p - lr/(1 - b1^t) m/(sqrt(v)/sqrt(1 - b2^t) + eps) */
static void adam(float *restrict p, const float *restrict g, float *restrict m, float *restrict v, size_t n,
                 const dt_learn_config *c, double lr, long t) {
    const float w1 = (float)(1.0 - c->beta1), b2 = (float)c->beta2, w2 = (float)(1.0 - c->beta2);
    const float c2 = (float)sqrt(1.0 - pow(c->beta2, (double)t)), eps = (float)c->adam_eps;
    const float step = (float)(-lr / (1.0 - pow(c->beta1, (double)t)));
    size_t i;
    for (i = 0; i < n; i++) {
        m[i] = m[i] + w1 * (g[i] - m[i]);
        v[i] = v[i] * b2 + w2 * (g[i] * g[i]);
        p[i] = p[i] + step * (m[i] / (sqrtf(v[i]) / c2 + eps));
    }
}

/* theta' <- theta' + tau (theta - theta') (Eqs. 12a-b) */
static void soft_update(float *restrict target, const float *restrict source, size_t n, float tau) {
    size_t i;
    for (i = 0; i < n; i++) target[i] = target[i] + tau * (source[i] - target[i]);
}

/* ---- the passes at four lanes (any target) ---------------------------------------------------------------- */
#define VW 4
#define NV (BLK / VW)
#define VF v4
#define AT(p) AT4(p)
#define SPLAT(x) SPLAT4(x)
#define RELU(z) ((v4)((v4i)(z) & ((z) > SPLAT4(0.0f))))     /* max(z, 0) */
#define WHERE(h, v) ((v4)((v4i)(v) & ((h) > SPLAT4(0.0f)))) /* v where h > 0, else 0 */
#define LANES(name) name##_4
#include "dualtrain_learn_lanes.inc"
#undef VW
#undef NV
#undef VF
#undef AT
#undef SPLAT
#undef RELU
#undef WHERE
#undef LANES

#if defined(__x86_64__) && defined(__GNUC__)
#define DT_LEARN_AVX 1
/* ---- the passes at eight lanes (x86-64 with AVX, compiled for it whatever the build's target) ------------- */
#pragma GCC push_options
#pragma GCC target("avx")
typedef float v8 __attribute__((vector_size(32)));
typedef int v8i __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4), may_alias));
#define VW 8
#define NV (BLK / VW)
#define VF v8
#define AT(p) (*(v8u *)(p))
#define SPLAT(x) ((v8){(x), (x), (x), (x), (x), (x), (x), (x)})
#define RELU(z) ((v8)((v8i)(z) & ((z) > SPLAT(0.0f))))
#define WHERE(h, v) ((v8)((v8i)(v) & ((h) > SPLAT(0.0f))))
#define LANES(name) name##_8
#include "dualtrain_learn_lanes.inc"
#pragma GCC pop_options
#else
#define DT_LEARN_AVX 0
#endif

/* The width a step runs at: the configuration's (4 or 8), or the widest this CPU runs (0). */
int dt_learn_lanes(const dt_learn_config *c) {
#if DT_LEARN_AVX
    const int avx = __builtin_cpu_supports("avx") != 0;
#else
    const int avx = 0;
#endif
    if (c->lanes == 4) return 4;
    if (c->lanes == 8) return avx ? 8 : 0;
    return avx ? 8 : 4;
}

int dt_learn_update(const dt_learn_config *c, dt_learn_seed *seeds, int n_seeds, long t, int update_targets) {
    int rc = dt_learn_check(c), k;
    if (rc != 0) return rc;
    if (t < 1) return -6;
    if (dt_learn_lanes(c) == 8) {
        for (k = 0; k < n_seeds; k++) update_one_8(c, &seeds[k], t, update_targets);
        return 0;
    }
    for (k = 0; k < n_seeds; k++) update_one_4(c, &seeds[k], t, update_targets);
    return 0;
}
