/* dualtrain's fused DDPG learning step: every seed's update (Algorithm 1, lines 9-13) for networks of one
 * hidden layer, in float32, without allocation.  Not part of the real-time core: it runs in training only.
 *
 * A network's parameters lie in one contiguous float block, in the order of torch's nn.Module.parameters():
 * W0 (hidden x inputs, row-major), b0 (hidden), W1 (1 x hidden), b1 (1).  The actor's inputs are the
 * observation (obs_dim), the critic's the observation and the action (obs_dim + 1). */
#ifndef DUALTRAIN_LEARN_H
#define DUALTRAIN_LEARN_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DT_LEARN_MAX_OBS 64     /* widest observation the step takes */
#define DT_LEARN_MAX_HIDDEN 4096 /* widest hidden layer the step takes */

typedef struct {
    int obs_dim;      /* n: the observation's size */
    int hidden;       /* H: the hidden layer's width */
    int batch;        /* B: transitions per step */
    double gamma;     /* the discount */
    double tau;       /* the soft target update's rate (Eq. 12) */
    double critic_lr; /* Adam's step size for the critic */
    double actor_lr;  /* Adam's step size for the actor */
    double beta1;     /* Adam's first-moment decay */
    double beta2;     /* Adam's second-moment decay */
    double adam_eps;  /* Adam's epsilon */
    int lanes;        /* vector width: 0 the widest this CPU runs (8 with AVX on x86-64, else 4), or 4, or 8 */
} dt_learn_config;

typedef struct {
    float *actor, *critic, *actor_target, *critic_target; /* the four networks' parameter blocks */
    float *actor_m, *actor_v, *critic_m, *critic_v;       /* Adam's moments, laid out as the parameters */
    const float *s, *a, *r, *s2, *d;  /* the minibatch: (B, n), (B, 1), (B, 1), (B, n), (B, 1), row-major */
    float *work;                      /* dt_learn_work_floats(config) floats of scratch */
    double critic_loss;               /* out: mean (Q(s, a) - y)^2 before the critic's step */
    double actor_loss;                /* out: -mean Q(s, mu(s)) through the updated critic, before the actor's step */
} dt_learn_seed;

/* Parameters of the actor and of the critic (floats in their blocks). */
size_t dt_learn_actor_floats(const dt_learn_config *c);
size_t dt_learn_critic_floats(const dt_learn_config *c);
/* Scratch one seed's step needs. */
size_t dt_learn_work_floats(const dt_learn_config *c);
/* 0 when the configuration is one the step takes; else a negative code naming the field (see the source). */
int dt_learn_check(const dt_learn_config *c);
/* The vector width the step runs at (4 or 8; every width gives the same bits), 0 for a width this CPU lacks. */
int dt_learn_lanes(const dt_learn_config *c);
/* One learning step of seeds [0, n_seeds): the critic's Adam step (line 11, loss mean (Q - y)^2 with
 * y = r + gamma (1 - d) Q'(s', mu'(s'))), then the actor's (line 12, loss -mean Q(s, mu(s)) through the updated
 * critic), both Adam's t-th step; then, when update_targets, theta' <- theta' + tau (theta - theta') (line 13).
 * Returns dt_learn_check's code. */
int dt_learn_update(const dt_learn_config *c, dt_learn_seed *seeds, int n_seeds, long t, int update_targets);

#ifdef __cplusplus
}
#endif
#endif
