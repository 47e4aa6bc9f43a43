/* dualtrain's fused DDPG learning step (see dualtrain_learn.h).
 *
 * Both networks are z = W0 x + b0, h = max(z, 0), out = w1 . h + b1, so one transition's gradients are a few
 * passes over the hidden layer:
 *   dL/dw1 = g h,  dL/db1 = g,  dL/dh = g w1,  gh = (g w1) [h > 0],  dL/dW0 = gh x^T,  dL/db0 = gh,
 *   dL/dx = W0^T gh
 * with g = dL/dout.  The step runs the minibatch transition by transition with every per-unit loop in blocks of
 * eight (vectorised by the compiler), each first-layer weight read from a transposed copy (unit-contiguous per
 * input), and sums its gradients in a fixed order: the same inputs give the same bits. */
#include "dualtrain_learn.h"

#include <math.h>
#include <string.h>

#define BLK 8

/* four floats as one value (GCC's and Clang's vector extension: one SSE register on x86-64, one NEON register on
 * arm64), read and written through unaligned, aliasing pointers and never passed by value; a block of eight units
 * is two of them */
typedef float v4 __attribute__((vector_size(16)));
typedef int v4i __attribute__((vector_size(16)));
typedef float v4u __attribute__((vector_size(16), aligned(4), may_alias));
#define AT4(p) (*(v4u *)(p))
#define SPLAT4(x) ((v4){(x), (x), (x), (x)})
#define RELU4(z) ((v4)((v4i)(z) & ((z) > SPLAT4(0.0f))))     /* max(z, 0) */
#define WHERE4(h, v) ((v4)((v4i)(v) & ((h) > SPLAT4(0.0f)))) /* v where h > 0, else 0 */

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

/* out = w1 . max(W0 x + b0, 0) + b1 for the net at p (W0T its transposed first layer); the hidden layer into h */
static float forward(const float *restrict p, const float *restrict W0T, const float *restrict x, int nin, int H,
                     float *restrict h) {
    const float *b0 = p + (size_t)H * nin, *w1 = b0 + H;
    float acc[BLK];
    v4 va = SPLAT4(0.0f), vb = va;
    int i = 0, k;
    for (; i + BLK <= H; i += BLK) {
        v4 za = AT4(b0 + i), zb = AT4(b0 + i + 4);
        for (k = 0; k < nin; k++) {
            const v4 xk = SPLAT4(x[k]);
            const float *col = W0T + (size_t)k * H + i;
            za += xk * AT4(col); /* z = W0 x + b0 */
            zb += xk * AT4(col + 4);
        }
        za = RELU4(za); /* h = max(z, 0) */
        zb = RELU4(zb);
        AT4(h + i) = za;
        AT4(h + i + 4) = zb;
        va += AT4(w1 + i) * za; /* w1 . h */
        vb += AT4(w1 + i + 4) * zb;
    }
    memcpy(acc, &va, sizeof va);
    memcpy(acc + 4, &vb, sizeof vb);
    for (; i < H; i++) {
        float zi = b0[i];
        for (k = 0; k < nin; k++) zi += x[k] * W0T[(size_t)k * H + i];
        h[i] = zi > 0.0f ? zi : 0.0f;
        acc[0] += w1[i] * h[i];
    }
    return sum8(acc) + w1[H];
}

/* Add one transition's gradients of the net at p for dL/dout = g (its input x, hidden layer h) to grad, the
 * first layer's transposed into dW0T. */
static void backward(const float *restrict p, const float *restrict x, const float *restrict h, float g, int nin,
                     int H, float *restrict grad, float *restrict dW0T) {
    const float *w1 = p + (size_t)H * nin + H;
    float *db0 = grad + (size_t)H * nin, *dw1 = db0 + H;
    const v4 vg = SPLAT4(g);
    int i = 0, k, u;
    for (; i + BLK <= H; i += BLK) {
        for (u = i; u < i + BLK; u += 4) {
            const v4 hv = AT4(h + u), gh = WHERE4(hv, vg * AT4(w1 + u)); /* gh = (g w1) [h > 0] */
            AT4(dw1 + u) += vg * hv;                                      /* dL/dw1 = g h */
            AT4(db0 + u) += gh;                                           /* dL/db0 = gh */
            for (k = 0; k < nin; k++) AT4(dW0T + (size_t)k * H + u) += gh * SPLAT4(x[k]); /* dL/dW0 = gh x^T */
        }
    }
    for (; i < H; i++) {
        const float ghi = h[i] > 0.0f ? g * w1[i] : 0.0f;
        dw1[i] += g * h[i];
        db0[i] += ghi;
        for (k = 0; k < nin; k++) dW0T[(size_t)k * H + i] += ghi * x[k];
    }
    grad[(size_t)H * nin + 2u * (size_t)H] += g; /* dL/db1 = g */
}

/* dL/dx[col] = W0[:, col] . gh for dL/dout = g, without the weights' gradients */
static float input_grad(const float *restrict p, const float *restrict W0T, const float *restrict h, float g,
                        int nin, int H, int col) {
    const float *w1 = p + (size_t)H * nin + H, *wc = W0T + (size_t)col * H;
    float acc[BLK];
    const v4 vg = SPLAT4(g);
    v4 va = SPLAT4(0.0f), vb = va;
    int i = 0;
    for (; i + BLK <= H; i += BLK) {
        const v4 ha = AT4(h + i), hb = AT4(h + i + 4);
        va += WHERE4(ha, vg * AT4(w1 + i)) * AT4(wc + i);
        vb += WHERE4(hb, vg * AT4(w1 + i + 4)) * AT4(wc + i + 4);
    }
    memcpy(acc, &va, sizeof va);
    memcpy(acc + 4, &vb, sizeof vb);
    for (; i < H; i++) acc[0] += (h[i] > 0.0f ? g * w1[i] : 0.0f) * wc[i];
    return sum8(acc);
}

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

static void update_one(const dt_learn_config *c, dt_learn_seed *sd, long t, int update_targets) {
    const int n = c->obs_dim, H = c->hidden, B = c->batch, nc = n + 1;
    const size_t Pa = dt_learn_actor_floats(c), Pc = dt_learn_critic_floats(c);
    const float gamma = (float)c->gamma, scale = (float)(2.0 / B), inv = (float)(-1.0 / B);
    float *ga = sd->work, *gc = ga + Pa, *Tat = gc + Pc, *Ta = Tat + (size_t)n * H, *dWa = Ta + (size_t)n * H;
    float *Tct = dWa + (size_t)n * H, *Tc = Tct + (size_t)nc * H, *dWc = Tc + (size_t)nc * H;
    float *h1 = dWc + (size_t)nc * H, *h2 = h1 + H, *h3 = h2 + H;
    float x[DT_LEARN_MAX_OBS + 1];
    double critic_loss = 0.0, actor_loss = 0.0;
    int b;

    /* line 11: the critic's step on (Q(s, a) - y)^2, y = r + gamma (1 - d) Q'(s', mu'(s')) (line 10) */
    memset(gc, 0, Pc * sizeof(float));
    memset(dWc, 0, (size_t)nc * H * sizeof(float));
    transpose(sd->actor_target, H, n, Tat);
    transpose(sd->critic_target, H, nc, Tct);
    transpose(sd->critic, H, nc, Tc);
    for (b = 0; b < B; b++) {
        const float *s2 = sd->s2 + (size_t)b * n, *s = sd->s + (size_t)b * n;
        float q2, y, q;
        memcpy(x, s2, (size_t)n * sizeof(float));
        x[n] = sigmoid(forward(sd->actor_target, Tat, s2, n, H, h1)); /* mu'(s') */
        q2 = forward(sd->critic_target, Tct, x, nc, H, h1);
        y = sd->r[b] + gamma * ((1.0f - sd->d[b]) * q2); /* y = r + gamma (1 - d) Q' */
        memcpy(x, s, (size_t)n * sizeof(float));
        x[n] = sd->a[b];
        q = forward(sd->critic, Tc, x, nc, H, h2);
        critic_loss += (double)(q - y) * (double)(q - y);
        backward(sd->critic, x, h2, (q - y) * scale, nc, H, gc, dWc); /* d/dq of mean (q - y)^2 */
    }
    untranspose(dWc, H, nc, gc);
    adam(sd->critic, gc, sd->critic_m, sd->critic_v, Pc, c, c->critic_lr, t);

    /* line 12: the actor's step on -Q(s, mu(s)), through the critic just updated */
    memset(ga, 0, Pa * sizeof(float));
    memset(dWa, 0, (size_t)n * H * sizeof(float));
    transpose(sd->actor, H, n, Ta);
    transpose(sd->critic, H, nc, Tc);
    for (b = 0; b < B; b++) {
        const float *s = sd->s + (size_t)b * n;
        float mu, dq_da;
        mu = sigmoid(forward(sd->actor, Ta, s, n, H, h1));
        memcpy(x, s, (size_t)n * sizeof(float));
        x[n] = mu;
        actor_loss -= (double)forward(sd->critic, Tc, x, nc, H, h3);
        dq_da = input_grad(sd->critic, Tc, h3, inv, nc, H, n);    /* d(-Q/B)/da */
        backward(sd->actor, s, h1, dq_da * (mu * (1.0f - mu)), n, H, ga, dWa); /* through the sigmoid */
    }
    untranspose(dWa, H, n, ga);
    adam(sd->actor, ga, sd->actor_m, sd->actor_v, Pa, c, c->actor_lr, t);

    sd->critic_loss = critic_loss / B;
    sd->actor_loss = actor_loss / B;
    if (update_targets) { /* line 13 */
        soft_update(sd->critic_target, sd->critic, Pc, (float)c->tau);
        soft_update(sd->actor_target, sd->actor, Pa, (float)c->tau);
    }
}

int dt_learn_update(const dt_learn_config *c, dt_learn_seed *seeds, int n_seeds, long t, int update_targets) {
    int rc = dt_learn_check(c), k;
    if (rc != 0) return rc;
    if (t < 1) return -6;
    for (k = 0; k < n_seeds; k++) update_one(c, &seeds[k], t, update_targets);
    return 0;
}
