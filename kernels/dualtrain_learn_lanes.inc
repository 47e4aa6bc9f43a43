/* The per-transition passes and one seed's step of dualtrain_learn.c, written once for vectors of VW lanes (a block
 * of BLK = 8 hidden units is NV = BLK / VW vectors) and included once per width: every lane computes what it
 * computes at any width, in the same order, so each width gives the same bits.  LANES(name) names a width's copy;
 * VF, AT, SPLAT, RELU and WHERE are its vector type and operations. */

/* out = w1 . max(W0 x + b0, 0) + b1 for the net at p (W0T its transposed first layer); the hidden layer into h */
static float LANES(forward)(const float *restrict p, const float *restrict W0T, const float *restrict x, int nin,
                            int H, float *restrict h) {
    const float *b0 = p + (size_t)H * nin, *w1 = b0 + H;
    float acc[BLK];
    VF va[NV];
    int i = 0, k, u;
    for (u = 0; u < NV; u++) va[u] = SPLAT(0.0f);
    for (; i + BLK <= H; i += BLK) {
        for (u = 0; u < NV; u++) {
            const int o = i + u * VW;
            VF z = AT(b0 + o);
            for (k = 0; k < nin; k++) z += SPLAT(x[k]) * AT(W0T + (size_t)k * H + o); /* z = W0 x + b0 */
            z = RELU(z);                                                            /* h = max(z, 0) */
            AT(h + o) = z;
            va[u] += AT(w1 + o) * z; /* w1 . h */
        }
    }
    memcpy(acc, va, sizeof acc); /* acc[j]: the units i + j of every block */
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
static void LANES(backward)(const float *restrict p, const float *restrict x, const float *restrict h, float g,
                            int nin, int H, float *restrict grad, float *restrict dW0T) {
    const float *w1 = p + (size_t)H * nin + H;
    float *db0 = grad + (size_t)H * nin, *dw1 = db0 + H;
    const VF vg = SPLAT(g);
    int i = 0, k, u;
    for (; i + BLK <= H; i += BLK) {
        for (u = 0; u < NV; u++) {
            const int o = i + u * VW;
            const VF hv = AT(h + o), gh = WHERE(hv, vg * AT(w1 + o)); /* gh = (g w1) [h > 0] */
            AT(dw1 + o) += vg * hv;                                   /* dL/dw1 = g h */
            AT(db0 + o) += gh;                                        /* dL/db0 = gh */
            for (k = 0; k < nin; k++) AT(dW0T + (size_t)k * H + o) += gh * SPLAT(x[k]); /* dL/dW0 = gh x^T */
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
static float LANES(input_grad)(const float *restrict p, const float *restrict W0T, const float *restrict h, float g,
                               int nin, int H, int col) {
    const float *w1 = p + (size_t)H * nin + H, *wc = W0T + (size_t)col * H;
    float acc[BLK];
    const VF vg = SPLAT(g);
    VF va[NV];
    int i = 0, u;
    for (u = 0; u < NV; u++) va[u] = SPLAT(0.0f);
    for (; i + BLK <= H; i += BLK)
        for (u = 0; u < NV; u++) {
            const int o = i + u * VW;
            va[u] += WHERE(AT(h + o), vg * AT(w1 + o)) * AT(wc + o);
        }
    memcpy(acc, va, sizeof acc);
    for (; i < H; i++) acc[0] += (h[i] > 0.0f ? g * w1[i] : 0.0f) * wc[i];
    return sum8(acc);
}

static void LANES(update_one)(const dt_learn_config *c, dt_learn_seed *sd, long t, int update_targets) {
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
        x[n] = sigmoid(LANES(forward)(sd->actor_target, Tat, s2, n, H, h1)); /* mu'(s') */
        q2 = LANES(forward)(sd->critic_target, Tct, x, nc, H, h1);
        y = sd->r[b] + gamma * ((1.0f - sd->d[b]) * q2); /* y = r + gamma (1 - d) Q' */
        memcpy(x, s, (size_t)n * sizeof(float));
        x[n] = sd->a[b];
        q = LANES(forward)(sd->critic, Tc, x, nc, H, h2);
        critic_loss += (double)(q - y) * (double)(q - y);
        LANES(backward)(sd->critic, x, h2, (q - y) * scale, nc, H, gc, dWc); /* d/dq of mean (q - y)^2 */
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
        mu = sigmoid(LANES(forward)(sd->actor, Ta, s, n, H, h1));
        memcpy(x, s, (size_t)n * sizeof(float));
        x[n] = mu;
        actor_loss -= (double)LANES(forward)(sd->critic, Tc, x, nc, H, h3);
        dq_da = LANES(input_grad)(sd->critic, Tc, h3, inv, nc, H, n);                  /* d(-Q/B)/da */
        LANES(backward)(sd->actor, s, h1, dq_da * (mu * (1.0f - mu)), n, H, ga, dWa); /* through the sigmoid */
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
