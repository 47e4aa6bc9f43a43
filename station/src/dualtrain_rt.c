/* dualtrain_rt: the one-sample implementation of the loop's safety arithmetic (see dualtrain_rt.h).
 *
 * Each function mirrors, operation for operation, the block (numpy) form in the Python packages
 * (shared_control.continuity, safety.watchdog, safety.guard), so that the two agree to the last bit
 * on finite inputs; the tests hold them equal.
 */
#include "dualtrain_rt.h"

#include <math.h>
#include <string.h>

#define D_FLOOR 1e-9 /* m: a smaller deviation is treated as this (no division by zero) */

int dt_rt_version(void) { return DT_RT_VERSION; }

static double dmin(double a, double b) { return b < a ? b : a; }
static double dmax(double a, double b) { return b > a ? b : a; }
static int finite3(const double x[3]) { return isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2]); }

/* ---- the continuity contract ------------------------------------------------------------------- */

static void caps(double d, double dt, const dt_rt_contract *c, double *v_cap, double *alpha) {
    double dd = d > D_FLOOR ? d : D_FLOOR;
    *v_cap = dmin((c->v_max - c->step_max) * dt / dd, c->a_max * dt / (2.0 * c->step_max));
    *alpha = 0.5 * c->a_max * dt * dt / dd;
}

double dt_rt_step_authority(double omega, double speed, double target, double d, double dt,
                            const dt_rt_contract *c, double rate_limit, double *delta) {
    double rem = target - omega, v_cap, alpha, s, dist, brake, s_new, nw;
    int up;
    if (rem == 0.0) { /* at the target; a speed left from the last sample was braked to <= alpha */
        *delta = 0.0;
        return omega;
    }
    caps(d, dt, c, &v_cap, &alpha);
    up = rem > 0.0;
    if (up) v_cap = dmin(v_cap, rate_limit * dt);
    s = up ? speed : -speed; /* speed towards the target */
    dist = fabs(rem);
    /* brake along a deceleration of alpha/2 so that the target is reached at <= alpha */
    brake = 4.0 * dist / (1.0 + sqrt(1.0 + 16.0 * dist / alpha));
    s_new = dmax(dmin(s + alpha, brake), s - alpha);
    s_new = dmin(s_new, v_cap);
    if (s_new >= dist && dist >= s - alpha) { /* arrives */
        *delta = rem;
        return target;
    }
    nw = up ? omega + s_new : omega - s_new;
    if (nw < 0.0) nw = 0.0;
    *delta = nw - omega;
    return nw;
}

static double ramp_length(double L, double V, double alpha) {
    double n = L <= 1.5 * V * V / alpha ? sqrt(6.0 * L / alpha) : L / V + 1.5 * V / alpha;
    return n + 3.0;
}

static double n_of(double T, double w, double u, double d0, double g, double dt, const dt_rt_contract *c) {
    double dh;
    if (!isfinite(T)) return INFINITY; /* an unbounded ramp stays unbounded */
    dh = dmax(d0 + g * T, D_FLOOR);
    double V = dmin((c->v_max - c->step_max) * dt / dh, c->a_max * dt / (2.0 * c->step_max));
    double alpha = 0.5 * c->a_max * dt * dt / dh;
    double rev = u / alpha;
    double L = w + u * (rev + 1.0);
    return L > 0.0 ? rev + 1.0 + ramp_length(L, V, alpha) : 0.0;
}

void dt_rt_rampdown_bound(double omega, double speed, double d, double dt, const dt_rt_contract *c,
                          double *T, double *d0, double *g) {
    double u = dmax(speed, 0.0), t;
    int k;
    *d0 = d + c->d_band;
    *g = c->d_rate_max * dt;
    double t1, t2, step, before;
    t = n_of(0.0, omega, u, *d0, *g, dt, c);
    t1 = t2 = t;
    for (k = 0; k < 12; k++) { /* a fixed point reached exactly stays there: stopping is bit-identical */
        double t_next = n_of(t, omega, u, *d0, *g, dt, c);
        if (t_next == t) {
            t2 = t1 = t;
            break;
        }
        t2 = t1;
        t1 = t;
        t = t_next;
    }
    /* the iterates rise to the least fixed point geometrically, at a rate r near g T / d_hat: extrapolate by
     * r / (1 - r) of the last step (Aitken), then certify with N(T) <= T (rampdown_bound's equal) */
    step = t - t1;
    before = t1 - t2;
    if (before > 0.0 && step >= 0.0 && step < before) {
        double r = step / before;
        t = t + step * r / (1.0 - r);
    }
    t = 1.02 * t + 1.0;
    *T = n_of(t, omega, u, *d0, *g, dt, c) <= t ? ceil(t) : INFINITY;
}

/* The closed-form spend bound of a ramp-down of bound T (from dt_rt_rampdown_bound) over its first n samples. */
static double spend_of(double omega, double speed, double n, double dt, const dt_rt_contract *c, double T,
                       double d0, double g) {
    double u, dh, alpha, wbar, k;
    if (!isfinite(T)) return omega > 0.0 ? INFINITY : 0.0;
    u = dmax(speed, 0.0);
    dh = dmax(d0 + g * T, D_FLOOR);
    alpha = 0.5 * c->a_max * dt * dt / dh;
    wbar = omega + u * (u / alpha + 1.0);
    k = dmin(n, T);
    /* sum_{j=1}^{k} (d0 + g j)^2 in closed form */
    return wbar * wbar * (k * d0 * d0 + d0 * g * k * (k + 1.0) + g * g * k * (k + 1.0) * (2.0 * k + 1.0) / 6.0);
}

double dt_rt_rampdown_spend(double omega, double speed, double d, double n, double dt,
                            const dt_rt_contract *c, double *T) {
    double d0, g;
    dt_rt_rampdown_bound(omega, speed, d, dt, c, T, &d0, &g);
    return spend_of(omega, speed, n, dt, c, *T, d0, g);
}

/* A check a planned ramp-down is to pass: base + reserve <= room and full <= budget, with reserve and full its
 * reserve (reserve_with) for the peak e2 over the rest samples of the window. */
typedef struct {
    double e2, rest, base, room, budget;
} plan_check;

/* dt_rt_rampdown_plan from its bound (T, d0, g), already computed by dt_rt_rampdown_bound; with a check (else
 * NULL), it stops as soon as what is left of the plan cannot fail the check, and then returns -1. */
static double plan_from(double omega, double speed, double d, double n, double dt, const dt_rt_contract *c,
                        double T, double d0, double g, const plan_check *check, double *in_window, double *total,
                        double *d_hat);

double dt_rt_rampdown_plan(double omega, double speed, double d, double n, double dt, const dt_rt_contract *c,
                           double *in_window, double *total, double *d_hat) {
    double T, d0, g;
    dt_rt_rampdown_bound(omega, speed, d, dt, c, &T, &d0, &g);
    return plan_from(omega, speed, d, n, dt, c, T, d0, g, NULL, in_window, total, d_hat);
}

static void reserve_with(double e2, double w, double rest, double T, double ramp, double ramp_all, double *reserve,
                         double *full);

/* sum_{j=a+1}^{b} (d0 + g j)^2 for b > a: m terms of an arithmetic progression, m times its mean's square plus its
 * spread, g^2 (m^3 - m) / 12 */
static double squares_between(double a, double b, double d0, double g) {
    double m = b - a, mid = d0 + g * 0.5 * (a + b + 1.0);
    return m > 0.0 ? m * mid * mid + g * g * m * (m * m - 1.0) / 12.0 : 0.0;
}

static double plan_from(double omega, double speed, double d, double n, double dt, const dt_rt_contract *c,
                        double T, double d0, double g, const plan_check *check, double *in_window, double *total,
                        double *d_hat) {
    double w = omega, s = speed, delta, c_j, in = 0.0, all = 0.0, v_cap, alpha, far, kin = dmin(floor(n), T);
    long j, limit;
    int early;
    *d_hat = isfinite(T) ? d0 + g * T : INFINITY;
    if (!isfinite(T)) {
        *in_window = *total = omega > 0.0 ? INFINITY : 0.0;
        return omega > 0.0 || speed != 0.0 ? INFINITY : 0.0;
    }
    if (T > DT_RT_PLAN_MAX) { /* a long ramp: its closed-form bound (above the plan's spend), in constant time */
        (void)d;
        *in_window = spend_of(omega, speed, n, dt, c, T, d0, g);
        *total = spend_of(omega, speed, INFINITY, dt, c, T, d0, g);
        return T;
    }
    limit = (long)T;
    caps(*d_hat, dt, c, &v_cap, &alpha); /* constant along the plan */
    far = (1.0 + 1e-9) / alpha;
    early = check != NULL && v_cap > 0.0 && alpha > 0.0; /* (what the early pass's argument needs) */
    for (j = 1; j <= limit && !(w == 0.0 && s == 0.0); j++) {
        if (early && (j & 7) == 0 && s <= 0.0) {
            /* Early pass, every 8 samples.  Once omega no longer rises (s <= 0), each later step has
             * x = -s + alpha > 0 and brake >= 0, so 0 <= s_new and omega never exceeds w from here: the rest of
             * the plan's spend is at most w^2 sum c_i^2 over the samples i = j .. T it may still take.  The reserve rises with the spends and with the length, so if
             * these bounds (1e-9 above them, far beyond the sums' rounding) pass the check, the plan does. */
            double up = 1.0 + 1e-9, r_in, r_all, reserve, full;
            r_in = (in + w * w * squares_between((double)(j - 1), kin, d0, g)) * up;
            r_all = (all + w * w * squares_between((double)(j - 1), T, d0, g)) * up;
            reserve_with(check->e2, omega, check->rest, T, r_in, r_all, &reserve, &full);
            if (check->base + reserve <= check->room && full <= check->budget) {
                *in_window = r_in;
                *total = r_all;
                return -1.0;
            }
        }
        /* dt_rt_step_authority towards 0 at d_hat, with its caps computed once */
        if (w == 0.0) {
            delta = 0.0;
        } else {
            double st = -s, dist = w, x = st + alpha, s_new;
            /* brake(dist) = alpha (q - 1) / 4 with q = sqrt(1 + 16 dist / alpha) is >= x exactly when
             * dist >= x / 2 + x^2 / alpha: far from 0 (with a margin of 1e-9, far above the rounding of this
             * test) min(x, brake) is x, no sqrt */
            if (x > 0.0 && dist >= x * (0.5 * alpha + x) * far) {
                s_new = dmin(x, v_cap);
            } else {
                double brake = 4.0 * dist / (1.0 + sqrt(1.0 + 16.0 * dist / alpha));
                s_new = dmin(dmax(dmin(x, brake), st - alpha), v_cap);
            }
            if (s_new >= dist && dist >= st - alpha) {
                delta = -w;
                w = 0.0;
            } else {
                double nw = w - s_new;
                if (nw < 0.0) nw = 0.0;
                delta = nw - w;
                w = nw;
            }
        }
        s = delta;
        c_j = d0 + g * (double)j;
        all += w * w * c_j * c_j;
        if ((double)j <= n) in += w * w * c_j * c_j;
    }
    *in_window = in;
    *total = all;
    return (double)(j - 1);
}

void dt_rt_rampdown_plan_many(int n, const double *omega, const double *speed, const double *d, const double *rest,
                              double dt, const dt_rt_contract *c, double *length, double *in_window, double *total) {
    int k;
    double dh;
    for (k = 0; k < n; k++)
        length[k] = dt_rt_rampdown_plan(omega[k], speed[k], d[k], rest[k], dt, c, &in_window[k], &total[k], &dh);
}

/* ---- the authority (Eq. 6) -------------------------------------------------------------------- */

double dt_rt_authority_step(dt_rt_authority *a, double dt, double d, const dt_rt_contract *c) {
    double delta;
    if (a->omega == a->target && a->speed == 0.0) return a->omega;
    a->omega = dt_rt_step_authority(a->omega, a->speed, a->target, d, dt, c, a->rate_limit, &delta);
    a->speed = delta;
    return a->omega;
}

void dt_rt_authority_ramp(dt_rt_authority *a, int n, double dt, const double *d, const dt_rt_contract *c,
                          double *out) {
    int j;
    for (j = 0; j < n; j++) {
        if (a->omega == a->target && a->speed == 0.0) {
            for (; j < n; j++) out[j] = a->omega;
            return;
        }
        out[j] = dt_rt_authority_step(a, dt, d ? d[j] : 0.0, c);
    }
}

static void set_target(dt_rt_authority *a, double w) { a->target = dmin(dmax(w, 0.0), a->max_authority); }

/* ---- the deviation screen --------------------------------------------------------------------- */

int dt_rt_screen_one(dt_rt_screen *s, const dt_rt_contract *c, double dt, const double dev[3], int usable,
                     int at_rest, int *changed) {
    int ok = usable, fr = at_rest || !s->started;
    double nrm;
    *changed = 0;
    if (ok && !fr) {
        double s0 = dev[0] - s->d[0], s1 = dev[1] - s->d[1], s2 = dev[2] - s->d[2];
        double lim = c->step_max * dt;
        double norm = sqrt(dev[0] * dev[0] + dev[1] * dev[1] + dev[2] * dev[2]);
        ok = s0 * s0 + s1 * s1 + s2 * s2 <= lim * lim && norm <= s->h + c->d_rate_max * dt + c->d_band;
    }
    if (ok) {
        s->d[0] = dev[0];
        s->d[1] = dev[1];
        s->d[2] = dev[2];
        s->bridged = 0;
        if (s->faulted) {
            s->faulted = 0;
            *changed = 1;
        }
    } else {
        s->bridged += 1;
        if (!s->faulted && s->bridged > c->bridge_samples) {
            s->faulted = 1;
            *changed = 1;
        }
    }
    nrm = sqrt(s->d[0] * s->d[0] + s->d[1] * s->d[1] + s->d[2] * s->d[2]);
    s->h = (ok && fr) ? nrm : dmin(s->h + c->d_rate_max * dt, nrm);
    s->started = 1; /* from the first sample on, accepted or not, the command has a past to be continuous with */
    return ok;
}

/* ---- the input watchdog ----------------------------------------------------------------------- */

int dt_rt_watch_one(dt_rt_console *con, const dt_rt_watch_config *cfg, double t, const double x[3],
                    long long tick, double info[2]) {
    int inside;
    info[0] = info[1] = 0.0;
    if (!(finite3(x) && isfinite(t))) return DT_RT_NONFINITE;
    inside = fabs(x[0]) <= cfg->workspace[0] && fabs(x[1]) <= cfg->workspace[1] && fabs(x[2]) <= cfg->workspace[2];
    if (t < con->last_t) {
        info[0] = t;
        info[1] = con->last_t;
        return DT_RT_OUT_OF_ORDER;
    }
    if (t == con->last_t) {
        if (tick - con->last_fresh_tick > (long long)nearbyint(cfg->stale_timeout / cfg->dt)) {
            info[0] = (double)(tick - con->last_fresh_tick) * cfg->dt;
            return DT_RT_STALE;
        }
        return DT_RT_OK; /* a repeat within the timeout is tolerated */
    }
    if (isfinite(con->last_t) && t - con->last_t > cfg->max_gap) {
        info[0] = t - con->last_t;
        con->last_t = t;
        con->last_fresh_tick = tick;
        return DT_RT_TIME_JUMP;
    }
    con->last_t = t;
    con->last_fresh_tick = tick;
    if (!inside) return DT_RT_OUTSIDE;
    if (con->has_last_x) {
        double da = x[0] - con->last_x[0], db = x[1] - con->last_x[1], dc = x[2] - con->last_x[2];
        double reach = cfg->max_speed * cfg->dt * (double)(tick - con->last_x_tick);
        if (da * da + db * db + dc * dc > reach * reach) {
            info[0] = sqrt(da * da + db * db + dc * dc);
            info[1] = (double)(tick - con->last_x_tick) * cfg->dt;
            return DT_RT_POSITION_JUMP;
        }
    }
    con->last_x[0] = x[0];
    con->last_x[1] = x[1];
    con->last_x[2] = x[2];
    con->has_last_x = 1;
    con->last_x_tick = tick;
    return DT_RT_OK;
}

/* ---- the budget guard ------------------------------------------------------------------------- */

void dt_rt_guard_reset(dt_rt_guard *g) {
    g->spent = g->peak = 0.0;
    g->n_peaks = 0;
    g->exhausted = 0;
    g->ramp_active = 0;
    g->ramp_w = g->ramp_s = g->ramp_d = 0.0;
    g->d_prev = 0.0;
    g->has_d_prev = 0;
    g->cuts = g->infeasible_samples = 0;
}

void dt_rt_guard_new_window(dt_rt_guard *g) {
    int m = g->memory < DT_RT_MEMORY_MAX ? g->memory : DT_RT_MEMORY_MAX, k;
    g->spent = 0.0;
    g->exhausted = 0;
    if (m > 0) { /* the last m peaks, oldest first */
        if (g->n_peaks == m) {
            for (k = 1; k < m; k++) g->peaks[k - 1] = g->peaks[k];
            g->n_peaks = m - 1;
        }
        g->peaks[g->n_peaks++] = g->peak;
    } else {
        g->n_peaks = 0;
    }
    g->peak = 0.0;
}

int dt_rt_guard_continue(dt_rt_guard *g, double *out, int j, int n, double dt, const dt_rt_contract *c) {
    for (; j < n; j++) {
        if (g->ramp_active) { /* the planned ramp-down, at its worst-case deviation */
            double delta, w = dt_rt_step_authority(g->ramp_w, g->ramp_s, 0.0, g->ramp_d, dt, c, 1.0, &delta);
            out[j] = w;
            g->ramp_w = w;
            g->ramp_s = delta;
            if (w == 0.0 && delta == 0.0) { /* ω is back at 0: the guard lets go (S + R(0) <= B holds again) */
                g->ramp_active = 0;
                g->exhausted = 0;
                out[j] = 0.0;
                return j + 1;
            }
        } else if (g->exhausted) {
            out[j] = 0.0;
        } else {
            return j;
        }
    }
    return j;
}

/* Is w a step from (w_prev, s_prev) within the contract at deviation d (the caps of dt_rt_step_authority)? */
static int contract_step(double w, double w_prev, double s_prev, double d, double dt, const dt_rt_contract *c) {
    double v_cap, alpha, step = w - w_prev, tol = 1e-12;
    caps(d, dt, c, &v_cap, &alpha);
    return w >= 0.0 && fabs(step) <= v_cap * (1.0 + tol) && fabs(step - s_prev) <= alpha * (1.0 + tol) + 1e-15;
}

/* The guard's reserve for the expert's own error (a desired reference): its recent peak, with the margin; the
 * current window's peak taken (1 + growth) times larger (as it may be later in the window). */
static double peak_reserve(const dt_rt_guard *g, double growth) {
    double e2 = 0.0;
    int k;
    if (g->reserve_peak) {
        e2 = g->peak * (1.0 + growth);
        for (k = 0; k < g->n_peaks; k++) e2 = dmax(e2, g->peaks[k]);
        e2 *= 1.0 + g->reserve_margin;
    }
    return e2;
}

/* A ramp-down's reserve from its spends (ramp in this window, ramp_all in all; T its length), the peak e2 added:
 * sum (e + c_j)^2 <= k e^2 + 2 e sqrt(k sum c^2) + sum c^2, then e^2 per sample. */
static void reserve_with(double e2, double w, double rest, double T, double ramp, double ramp_all, double *reserve,
                         double *full) {
    if (e2 > 0.0) {
        double e = sqrt(e2), kk = dmin(rest, T);
        *reserve = isfinite(ramp) ? rest * e2 + 2.0 * e * sqrt(kk * ramp) + ramp : INFINITY;
        if (isfinite(T) && isfinite(ramp_all))
            *full = T * e2 + 2.0 * e * sqrt(T * ramp_all) + ramp_all;
        else
            *full = w > 0.0 ? INFINITY : 0.0;
        return;
    }
    *reserve = ramp;
    *full = ramp_all;
}

/* The reserve of a ramp-down started after the sample: in this window (*reserve) and in all (*full). */
static void reserve_of(const dt_rt_guard *g, double w, double speed, double d, double rest, double dt,
                       const dt_rt_contract *c, int plan, const double bound[3], double spent, double budget,
                       double *reserve, double *full) {
    /* plan: the planned ramp-down's own spend; else the closed-form bound above it (a cheap first pass);
     * bound: (T, d0, g) of dt_rt_rampdown_bound for (w, speed, d), computed once for both passes.  The plan
     * stops early where the check spent + reserve <= budget (and full <= budget) can no longer fail: the reserve
     * is then that of its bounds, which pass the check as the plan's own spend would. */
    double ramp, ramp_all, dh, T = bound[0], e2 = peak_reserve(g, 0.0);
    if (plan) {
        const plan_check check = {e2, rest, spent, budget, budget};
        double L = plan_from(w, speed, d, rest, dt, c, bound[0], bound[1], bound[2], &check, &ramp, &ramp_all, &dh);
        if (L >= 0.0) T = L;
    } else {
        ramp = spend_of(w, speed, rest, dt, c, bound[0], bound[1], bound[2]);
        ramp_all = spend_of(w, speed, INFINITY, dt, c, bound[0], bound[1], bound[2]);
    }
    reserve_with(e2, w, rest, T, ramp, ramp_all, reserve, full);
}

static double guard_one(dt_rt_guard *g, double omega, const double xe[3], const double xt[3], const double xref[3],
                        int k0, int M, double eps, double dt, const dt_rt_contract *c, double omega_prev,
                        double speed_prev, int window_opened) {
    double e_ = g->rmse_limit > 0.0 ? g->rmse_limit : eps;
    double budget, D[3], E[3], dd, ed, ee, d, out = omega, spend, total, reserve, full, rest;
    int k;
    if (k0 == 0 && !window_opened) dt_rt_guard_new_window(g);
    budget = (double)M * e_ * e_ * (1.0 - g->budget_margin) * (1 - 1e-12);
    for (k = 0; k < 3; k++) {
        D[k] = xt[k] - xe[k];
        E[k] = xe[k] - xref[k];
    }
    dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2];
    ed = E[0] * D[0] + E[1] * D[1] + E[2] * D[2];
    ee = E[0] * E[0] + E[1] * E[1] + E[2] * E[2];
    d = sqrt(dd);
    rest = (double)(M - (k0 + 1));
    g->peak = dmax(g->peak, ee);
    /* check the proposal: always outside a ramp-down; during one, a proposal that is a contract step from the
     * ramp's last state ends the ramp early when it passes (the check is the invariant S + R <= B) */
    if (!(g->ramp_active || g->exhausted) || (g->ramp_active && contract_step(omega, omega_prev, speed_prev, d, dt, c))) {
        spend = ee + 2.0 * omega * ed + omega * omega * dd; /* |E + omega D|^2 */
        total = g->spent + spend;
        double bound[3];
        dt_rt_rampdown_bound(omega, omega - omega_prev, d, dt, c, &bound[0], &bound[1], &bound[2]);
        reserve_of(g, omega, omega - omega_prev, d, rest, dt, c, 0, bound, total, budget, &reserve, &full);
        if (total + reserve > budget || full > budget)
            reserve_of(g, omega, omega - omega_prev, d, rest, dt, c, 1, bound, total, budget, &reserve, &full);
        if (!(total + reserve > budget || full > budget)) {
            g->ramp_active = 0;
            g->exhausted = 0;
            g->spent = total;
            g->d_prev = d;
            g->has_d_prev = 1;
            return omega;
        }
    }
    if (!(g->ramp_active || g->exhausted)) { /* the proposal failed: the ramp-down the last check reserved for */
        if (budget - g->spent < ee * (1 + rest)) g->infeasible_samples += 1; /* the expert alone overspends */
        /* the ramp-down the last sample's check reserved for: from its state, at its planned deviation */
        { /* the plan's deviation d_hat = d0 + g T: its bound alone gives it (dt_rt_rampdown_plan's *d_hat) */
            double T, d0, gg;
            dt_rt_rampdown_bound(omega_prev, speed_prev, g->has_d_prev ? g->d_prev : d, dt, c, &T, &d0, &gg);
            g->ramp_d = isfinite(T) ? d0 + gg * T : d + c->d_band;
        }
        g->ramp_active = 1;
        g->ramp_w = omega_prev;
        g->ramp_s = speed_prev;
        g->exhausted = 1;
    }
    dt_rt_guard_continue(g, &out, 0, 1, dt, c);
    g->cuts += out < omega;
    g->spent += ee + 2.0 * out * ed + out * out * dd;
    g->d_prev = d;
    g->has_d_prev = 1;
    return out;
}

double dt_rt_guard_one(dt_rt_guard *g, double omega, const double xe[3], const double xt[3],
                       const double xref[3], int k0, int M, double eps, double dt, const dt_rt_contract *c,
                       double omega_prev, double speed_prev) {
    return guard_one(g, omega, xe, xt, xref, k0, M, eps, dt, c, omega_prev, speed_prev, 0);
}

void dt_rt_guard_rows(dt_rt_guard *g, int n, const double *omega, const double *xe, const double *xt,
                      const double *xref, int k0, int M, double eps, double dt, const dt_rt_contract *c,
                      double omega_prev, double speed_prev, int window_opened, double *out) {
    int j;
    for (j = 0; j < n; j++) {
        double w_prev = j ? out[j - 1] : omega_prev;
        double s_prev = j ? out[j - 1] - (j > 1 ? out[j - 2] : omega_prev) : speed_prev;
        out[j] = guard_one(g, omega[j], xe + 3 * j, xt + 3 * j, xref + 3 * j, k0 + j, M, eps, dt, c, w_prev, s_prev,
                           j == 0 && window_opened);
    }
}

/* ---- the loop's authority stage --------------------------------------------------------------- */

void dt_rt_fuse_rows(int n, const double *xe, const double *dev, const unsigned char *usable,
                     const double *xref, int i0, int M, double eps, double dt, const dt_rt_contract *c,
                     dt_rt_authority *a, dt_rt_screen *s, dt_rt_guard *g, double decision_target,
                     double *omega, double *used, double *command, unsigned *flags) {
    int j, k;
    for (j = 0; j < n; j++) {
        int changed, at_rest = a->omega == 0.0 && a->speed == 0.0;
        unsigned f = 0;
        double w_prev, s_prev, w, gw, nrm, xt[3];
        if (dt_rt_screen_one(s, c, dt, dev + 3 * j, usable[j], at_rest, &changed)) f |= DT_RT_ACCEPTED;
        if (changed) { /* a fault began (decay to 0) or ended (back towards the decision) */
            set_target(a, s->faulted ? 0.0 : decision_target);
            f |= s->faulted ? DT_RT_FAULT_BEGAN : DT_RT_FAULT_CLEARED;
        }
        w_prev = a->omega;
        s_prev = a->speed;
        nrm = sqrt(s->d[0] * s->d[0] + s->d[1] * s->d[1] + s->d[2] * s->d[2]);
        w = dt_rt_authority_step(a, dt, nrm, c);
        gw = w;
        if (g != NULL) {
            for (k = 0; k < 3; k++) xt[k] = xe[3 * j + k] + s->d[k];
            gw = dt_rt_guard_one(g, w, xe + 3 * j, xt, xref + 3 * j, i0 + j, M, eps, dt, c, w_prev, s_prev);
        }
        if (gw < w - 1e-15) f |= DT_RT_GUARD;
        if (gw != w) { /* the guard set the applied authority (within the contract): continue from there */
            a->omega = gw;
            a->speed = gw - w_prev;
        }
        omega[j] = gw;
        for (k = 0; k < 3; k++) used[3 * j + k] = s->d[k];
        if (command != NULL) /* Eq. (1): (1 - w) X_E + w X_T = X_E + w (X_T - X_E) */
            for (k = 0; k < 3; k++) command[3 * j + k] = xe[3 * j + k] + gw * s->d[k];
        flags[j] = f;
    }
}

/* ---- the predictive filter's re-projection inside the window ------------------------------------ */

static void filter_reset(dt_rt_filter *f) {
    f->dd = f->ed = f->ee = 0.0;
    f->warm = 0;
    f->bound = f->cap = INFINITY;
    f->due = f->ready = 0;
    f->pending = INFINITY;
    f->interventions = 0;
}

/* The forecast takes one sample: D the deviation fused, E = X_E - X_ref. */
static void filter_take(dt_rt_filter *f, const double D[3], const double E[3]) {
    double dd = D[0] * D[0] + D[1] * D[1] + D[2] * D[2], ed = E[0] * D[0] + E[1] * D[1] + E[2] * D[2];
    double ee = E[0] * E[0] + E[1] * E[1] + E[2] * E[2], a = 1.0 / (f->memory > 1.0 ? f->memory : 1.0);
    if (!f->warm) {
        f->dd = dd, f->ed = ed, f->ee = ee;
        f->warm = 1;
        return;
    }
    f->dd += a * (dd - f->dd);
    f->ed += a * (ed - f->ed);
    f->ee += a * (ee - f->ee);

}

/* The largest w >= 0 with a w^2 + 2 b w + c <= 0 (a > 0); 0 when none is. */
static double upper_root(double a, double b, double c) {
    double disc = b * b - a * c;
    if (!(disc >= 0.0) || !(a > 0.0)) return 0.0;
    return dmax((-b + sqrt(disc)) / a, 0.0);
}

/* Would the guard keep omega = w over the next K samples (K = the filter's lookahead) under the forecast (spend s
 * per sample, deviation d)?  Its check, S_i + s + reserve(w, rest_i) <= B (and the whole planned ramp-down within
 * one budget), at the sample K from now: after it omega may still come down within the contract, which is what
 * the reserve pays for, so a later need to come down is met then (by the filter, or by the guard). */
static int guard_keeps(const dt_rt_core *core, double w, double s, double d, double left, double R) {
    const dt_rt_guard *g = &core->guard;
    double bound[3], ramp, ramp_all, L, dh, reserve, full, rest, e2, budget, K;
    double eps = g->rmse_limit > 0.0 ? g->rmse_limit : core->rmse_limit;
    if (w <= 0.0) return 1;
    budget = (double)core->window_samples * eps * eps * (1.0 - g->budget_margin) * (1 - 1e-12);
    e2 = peak_reserve(g, core->filter.peak_growth); /* the expert's peak as it may grow in the window */
    K = dmin((double)core->filter.lookahead, R - 1.0);
    rest = R - 1.0 - K;
    dt_rt_rampdown_bound(w, 0.0, d, core->dt, &core->contract, &bound[0], &bound[1], &bound[2]);
    if (!isfinite(bound[0])) return 0;
    /* the closed-form spend first (above the plan's): when it fits, the plan does */
    ramp = spend_of(w, 0.0, rest, core->dt, &core->contract, bound[0], bound[1], bound[2]);
    ramp_all = spend_of(w, 0.0, INFINITY, core->dt, &core->contract, bound[0], bound[1], bound[2]);
    reserve_with(e2, w, rest, bound[0], ramp, ramp_all, &reserve, &full);
    if ((K + 1.0) * s + reserve <= left && full <= budget) return 1;
    {
        const plan_check check = {e2, rest, (K + 1.0) * s, left, budget}; /* the same check: the plan may stop early */
        L = plan_from(w, 0.0, d, rest, core->dt, &core->contract, bound[0], bound[1], bound[2], &check, &ramp,
                      &ramp_all, &dh);
    }
    if (L < 0.0) return 1;
    reserve_with(e2, w, rest, L, ramp, ramp_all, &reserve, &full);
    return (K + 1.0) * s + reserve <= left && full <= budget;
}

double dt_rt_filter_margin(const dt_rt_filter *f, double R, double M) {
    double end = M / 10.0; /* the margin grows to its full value over the window's last tenth */
    return (1.0 + f->margin * dmin(1.0, end / dmax(R, 1.0))) / sqrt(1.0 + f->tolerance * R / M);
}

double dt_rt_filter_bound(const dt_rt_core *core) {
    const dt_rt_filter *f = &core->filter;
    const dt_rt_guard *g = &core->guard;
    int M = core->window_samples, k;
    double eps = core->use_guard && g->rmse_limit > 0.0 ? g->rmse_limit : core->rmse_limit;
    double budget = (double)M * eps * eps * (1.0 - (core->use_guard ? g->budget_margin : 0.0)) * (1 - 1e-12);
    double left = budget - core->window_sumsq, R = (double)(M - core->sample_in_window);
    double m = dt_rt_filter_margin(f, R, (double)M), q_dd = m * m * f->dd, q_ed = m * f->ed, q_ee = f->ee, w, lo, hi;
    if (!(left > 0.0) || R < 1.0) return 0.0;
    /* the forecast: the largest constant w with S + R (ee + 2 w ed + w^2 dd) <= B, D taken m times larger */
    w = dmin(upper_root(R * q_dd, R * q_ed, R * q_ee - left), core->proposal);
    if (!core->use_guard || guard_keeps(core, w, q_ee + 2.0 * w * q_ed + w * w * q_dd, sqrt(f->dd), left, R))
        return w;
    /* the guard would cut it: the largest the guard keeps, by bisection (its reserve rises steeply with w), from
     * the last re-projection's (it moves little between two) */
    lo = 0.0, hi = w, k = 0;
    if (f->cap < w) {
        double c = f->cap;
        if (guard_keeps(core, c, q_ee + 2.0 * c * q_ed + c * c * q_dd, sqrt(f->dd), left, R)) lo = c, k = 3;
        else hi = c;
    }
    for (; k < 6; k++) {
        double mid = 0.5 * (lo + hi);
        if (guard_keeps(core, mid, q_ee + 2.0 * mid * q_ed + mid * mid * q_dd, sqrt(f->dd), left, R)) lo = mid;
        else hi = mid;
    }
    return lo;
}

void dt_rt_core_idle(dt_rt_core *core) {
    dt_rt_filter *f = &core->filter;
    if (!core->use_filter || !f->due) return;
    f->pending = dt_rt_filter_bound(core);
    f->cap = f->pending;
    f->due = 0;
    f->ready = 1;
}

/* ---- the station's core ------------------------------------------------------------------------ */

void dt_rt_core_defaults(dt_rt_core *core) {
    int k;
    memset(core, 0, sizeof *core);
    core->dt = DT_RT_DEFAULT_DT;
    core->window_samples = (int)floor(DT_RT_DEFAULT_WINDOW / DT_RT_DEFAULT_DT + 0.5);
    core->rmse_limit = DT_RT_DEFAULT_RMSE_LIMIT;
    core->desired_reference = 0;
    core->decision_timeout = DT_RT_DEFAULT_DECISION_TIMEOUT;
    core->use_watchdog = 1;
    core->use_guard = 1;
    core->contract.v_max = DT_RT_DEFAULT_V_MAX;
    core->contract.a_max = DT_RT_DEFAULT_A_MAX;
    core->contract.step_max = DT_RT_DEFAULT_STEP_MAX;
    core->contract.d_rate_max = DT_RT_DEFAULT_D_RATE_MAX;
    core->contract.d_band = DT_RT_DEFAULT_D_BAND;
    core->contract.bridge_samples = DT_RT_DEFAULT_BRIDGE_SAMPLES;
    core->watch.dt = DT_RT_DEFAULT_DT;
    core->watch.stale_timeout = DT_RT_DEFAULT_STALE_TIMEOUT;
    core->watch.max_gap = DT_RT_DEFAULT_MAX_GAP;
    core->watch.max_speed = DT_RT_DEFAULT_MAX_SPEED;
    for (k = 0; k < 3; k++) core->watch.workspace[k] = DT_RT_DEFAULT_WORKSPACE;
    core->authority.max_authority = DT_RT_DEFAULT_MAX_AUTHORITY;
    core->authority.rate_limit = DT_RT_DEFAULT_RATE_LIMIT;
    core->guard.reserve_peak = 1;
    core->guard.reserve_margin = DT_RT_DEFAULT_RESERVE_MARGIN;
    core->guard.memory = DT_RT_DEFAULT_MEMORY;
    core->guard.budget_margin = 0.0;
    core->use_filter = 0; /* the station switches it on (its default); a session when it has the filter */
    core->filter.period = DT_RT_DEFAULT_REPROJECT_PERIOD;
    core->filter.memory = DT_RT_DEFAULT_REPROJECT_MEMORY;
    core->filter.margin = DT_RT_DEFAULT_REPROJECT_MARGIN;
    core->filter.tolerance = DT_RT_DEFAULT_REPROJECT_TOLERANCE;
    core->filter.hysteresis = DT_RT_DEFAULT_REPROJECT_HYSTERESIS;
    core->filter.peak_growth = DT_RT_DEFAULT_REPROJECT_PEAK_GROWTH;
    core->filter.lookahead = DT_RT_DEFAULT_REPROJECT_LOOKAHEAD;
    dt_rt_core_reset(core, 0.0);
}

void dt_rt_core_reset(dt_rt_core *core, double initial_omega) {
    double w = isfinite(initial_omega) ? initial_omega : 0.0;
    dt_rt_console fresh;
    memset(&fresh, 0, sizeof fresh);
    fresh.last_t = -INFINITY;
    core->expert = core->trainee = fresh;
    memset(&core->screen, 0, sizeof core->screen);
    core->authority.omega = dmin(dmax(w, 0.0), core->authority.max_authority);
    core->authority.target = core->authority.omega;
    core->authority.speed = 0.0;
    dt_rt_guard_reset(&core->guard);
    filter_reset(&core->filter);
    core->decision_target = core->proposal = core->authority.target;
    core->decided = 0;
    core->takeover = 0;
    core->tick = 0;
    core->sample_in_window = 0;
    core->window_sumsq = core->window_omega_sum = core->last_window_rmse = 0.0;
    core->command[0] = core->command[1] = core->command[2] = 0.0;
    core->has_command = 0;
    core->stopped = 0;
}

int dt_rt_core_decide(dt_rt_core *core, double action) {
    if (!isfinite(action)) return 0;
    action = dmin(dmax(action, 0.0), 1.0);
    return dt_rt_core_decide_target(core, core->authority.max_authority * action,
                                    core->authority.max_authority * action); /* Eq. (6) */
}

int dt_rt_core_decide_target(dt_rt_core *core, double proposal, double target) {
    double zeta = core->authority.max_authority;
    if (!isfinite(proposal) || !isfinite(target) || core->stopped) return 0;
    core->proposal = core->takeover ? 0.0 : dmin(dmax(proposal, 0.0), zeta);
    core->decision_target = dmin(dmin(dmax(target, 0.0), zeta), core->proposal);
    core->decided = 1;
    core->filter.ready = 0; /* a re-projection prepared for the old proposal is done again */
    if (!core->screen.faulted) set_target(&core->authority, core->decision_target);
    return 1;
}

void dt_rt_core_takeover(dt_rt_core *core) {
    core->takeover = 1;
    core->decision_target = core->proposal = 0.0;
    core->authority.target = 0.0;
}

void dt_rt_tick(dt_rt_core *core, const dt_rt_in *in, dt_rt_out *out) {
    double xr_ref[3], omega, used[3], e[3];
    unsigned char usable;
    unsigned f = 0;
    int k;
    memset(out, 0, sizeof *out);
    if (core->stopped) {
        memcpy(out->command, core->command, sizeof core->command);
        out->flags = DT_RT_STOPPED | DT_RT_EXPERT_HOLD;
        return;
    }
    if (core->sample_in_window == 0 && core->decided) f |= DT_RT_DECISION;
    if (!core->decided && !core->takeover && (double)core->sample_in_window * core->dt >= core->decision_timeout &&
        core->decision_target != 0.0) { /* no decision in time: the expert alone */
        core->decision_target = 0.0;
        set_target(&core->authority, 0.0);
        f |= DT_RT_DECISION_TIMEOUT;
    }
    if (core->use_watchdog) {
        out->expert_event =
            dt_rt_watch_one(&core->expert, &core->watch, in->t_expert, in->x_expert, core->tick, out->expert_info);
        out->trainee_event =
            dt_rt_watch_one(&core->trainee, &core->watch, in->t_trainee, in->x_trainee, core->tick, out->trainee_info);
    } else {
        out->expert_event = finite3(in->x_expert) ? DT_RT_OK : DT_RT_NONFINITE;
        out->trainee_event = finite3(in->x_trainee) ? DT_RT_OK : DT_RT_NONFINITE;
    }
    core->tick += 1;
    if (out->expert_event != DT_RT_OK || (core->desired_reference && !finite3(in->x_reference))) {
        core->stopped = 1; /* hold the last safe command and stop */
        memcpy(out->command, core->command, sizeof core->command);
        out->omega = core->authority.omega;
        out->flags = f | DT_RT_EXPERT_HOLD | DT_RT_STOPPED;
        return;
    }
    usable = out->trainee_event == DT_RT_OK && finite3(in->x_trainee);
    if (!usable) f |= DT_RT_TRAINEE_FALLBACK;
    for (k = 0; k < 3; k++) {
        xr_ref[k] = core->desired_reference ? in->x_reference[k] : in->x_expert[k];
        out->deviation[k] = usable ? in->x_trainee[k] - in->x_expert[k] : 0.0;
    }
    if (core->use_filter && core->decided && !core->takeover && core->sample_in_window > 0 &&
        core->sample_in_window % (core->filter.period > 0 ? core->filter.period : 1) == 0) {
        /* the filter projects the window's proposal again, from what the window has measured so far (computed in
         * the last period's idle time, dt_rt_core_idle, or now) */
        double b, t, cur = core->decision_target;
        if (!core->filter.ready) {
            core->filter.due = 1;
            dt_rt_core_idle(core);
        }
        b = core->filter.pending;
        core->filter.ready = 0;
        t = dmin(core->proposal, b);
        if (t > cur && t < cur + core->filter.hysteresis && t < core->proposal) t = cur; /* a small rise waits */
        core->filter.bound = b;
        core->filter.interventions += t < core->proposal;
        core->decision_target = t;
        if (!core->screen.faulted) set_target(&core->authority, t);
    }
    {
        unsigned rf;
        dt_rt_fuse_rows(1, in->x_expert, out->deviation, &usable, xr_ref, core->sample_in_window,
                        core->window_samples, core->rmse_limit, core->dt, &core->contract, &core->authority,
                        &core->screen, core->use_guard ? &core->guard : NULL, core->decision_target, &omega, used,
                        out->command, &rf);
        f |= rf;
    }
    for (k = 0; k < 3; k++) {
        out->deviation[k] = used[k];
        e[k] = out->command[k] - xr_ref[k];
        core->command[k] = out->command[k];
    }
    if (core->use_filter) {
        double E[3];
        int next = core->sample_in_window + 1, period = core->filter.period > 0 ? core->filter.period : 1;
        for (k = 0; k < 3; k++) E[k] = in->x_expert[k] - xr_ref[k];
        filter_take(&core->filter, used, E);
        core->filter.due = next < core->window_samples && next % period == 0 && core->decided && !core->takeover;
        core->filter.ready = 0;
        if (core->decided && core->decision_target < core->proposal && omega < core->proposal) f |= DT_RT_FILTER;
    }
    core->has_command = 1;
    out->omega = omega;
    out->error_sq = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
    core->window_sumsq += out->error_sq;
    core->window_omega_sum += omega;
    core->sample_in_window += 1;
    if (core->sample_in_window >= core->window_samples) { /* Eq. (9): the window's RMSE */
        core->last_window_rmse = sqrt(core->window_sumsq / (double)core->window_samples);
        core->window_sumsq = core->window_omega_sum = 0.0;
        core->sample_in_window = 0;
        core->decided = 0;
        f |= DT_RT_WINDOW_END;
    }
    out->flags = f;
}

int dt_rt_tick_rows(dt_rt_core *core, int n, const dt_rt_in *in, dt_rt_out *out) {
    int j;
    core->rows_guard = core->rows_filter = core->rows_cut = core->rows_unusual = 0;
    for (j = 0; j < n; j++) {
        unsigned f;
        dt_rt_tick(core, in + j, out + j);
        f = out[j].flags;
        core->rows_guard += (f & DT_RT_GUARD) != 0u;
        core->rows_filter += (f & DT_RT_FILTER) != 0u;
        core->rows_cut += (f & (DT_RT_GUARD | DT_RT_FILTER)) != 0u;
        core->rows_unusual += (f | DT_RT_ROUTINE) != DT_RT_ROUTINE || !(f & DT_RT_ACCEPTED) || out[j].expert_event != 0
                              || out[j].trainee_event != 0;
        if (f & DT_RT_STOPPED) return j + 1;
        dt_rt_core_idle(core);
    }
    return n;
}

void dt_rt_fill_in(int n, const double *t_expert, const double *x_expert, const double *t_trainee,
                   const double *x_trainee, const double *x_reference, dt_rt_in *in) {
    int j, k;
    for (j = 0; j < n; j++) {
        in[j].t_expert = t_expert[j];
        in[j].t_trainee = t_trainee[j];
        for (k = 0; k < 3; k++) {
            in[j].x_expert[k] = x_expert[3 * j + k];
            in[j].x_trainee[k] = x_trainee[3 * j + k];
            if (x_reference) in[j].x_reference[k] = x_reference[3 * j + k];
        }
    }
}

void dt_rt_rows_errors(int n, const dt_rt_out *out, const double *ref, double *sq, double *steps) {
    int j;
    for (j = 0; j < n; j++) {
        double d0 = out[j].command[0] - ref[3 * j], d1 = out[j].command[1] - ref[3 * j + 1],
               d2 = out[j].command[2] - ref[3 * j + 2];
        sq[j] = (d0 * d0 + d2 * d2) + d1 * d1;
    }
    for (j = 0; j + 1 < n; j++) steps[j] = fabs(out[j + 1].omega - out[j].omega);
}

/* ---- whole paths, for what is checked before a session (a drawn trainee) or outside one ---------- */

int dt_rt_screen_clean(const dt_rt_contract *c, double dt, int n, const double *dev) {
    dt_rt_screen s;
    int j, changed;
    memset(&s, 0, sizeof s);
    for (j = 0; j < n; j++)
        if (!dt_rt_screen_one(&s, c, dt, dev + 3 * j, 1, 0, &changed)) return j;
    return n;
}

void dt_rt_watch_rows(dt_rt_console *con, const dt_rt_watch_config *cfg, int n, const double *t, const double *x,
                      long long tick0, int *codes, double *info) {
    int j;
    for (j = 0; j < n; j++) codes[j] = dt_rt_watch_one(con, cfg, t[j], x + 3 * j, tick0 + j, info + 2 * j);
}
