/* dualtrain_rt: the per-sample, safety-critical arithmetic of the dual-user training loop.
 *
 * One implementation of each one-sample rule, shared by the 1 kHz station and by the Python
 * session's tick (through the cffi binding _dualtrain_rt): the input watchdog, the deviation
 * screen and its bridging, the authority of Eq. (6) moved within the command-continuity
 * contract, the per-window RMSE budget guard that plans its ramp-down, fusion Eq. (1) and the
 * window accumulators of Eq. (9).
 *
 * C99, libc (libm) only.  No function allocates, locks, or makes a system call; every state is a
 * fixed-size struct the caller owns.  Inputs may be any doubles (NaN, inf): they are screened
 * before any arithmetic that could raise a floating-point exception on them.
 */
#ifndef DUALTRAIN_RT_H
#define DUALTRAIN_RT_H

#ifdef __cplusplus
extern "C" {
#endif

#define DT_RT_VERSION 1
#define DT_RT_MEMORY_MAX 32 /* most windows of expert-alone peaks the guard remembers */
#define DT_RT_PLAN_MAX 512  /* longest ramp-down planned sample by sample; a longer one is bounded in closed form */

/* Watchdog event codes (dt_rt_watch_one) */
#define DT_RT_OK 0
#define DT_RT_NONFINITE 1
#define DT_RT_OUT_OF_ORDER 2
#define DT_RT_STALE 3
#define DT_RT_TIME_JUMP 4
#define DT_RT_OUTSIDE 5
#define DT_RT_POSITION_JUMP 6

/* Per-sample flags of dt_rt_fuse_rows and dt_rt_tick */
#define DT_RT_ACCEPTED 1u          /* the trainee's deviation was accepted (else bridged: held) */
#define DT_RT_FAULT_BEGAN 2u       /* bridging ran out: the authority decays to 0 */
#define DT_RT_FAULT_CLEARED 4u     /* the first accepted sample after a fault: back to the decision */
#define DT_RT_GUARD 8u             /* the budget guard lowered ω at this sample */
#define DT_RT_TRAINEE_FALLBACK 16u /* the trainee's console sample was unusable (watchdog) */
#define DT_RT_EXPERT_HOLD 32u      /* the expert's sample was unusable: the last command is held */
#define DT_RT_STOPPED 64u          /* the core has stopped (sticky) */
#define DT_RT_DECISION 128u        /* a decision was applied at this sample */
#define DT_RT_DECISION_TIMEOUT 256u /* no decision for this window in time: target 0 (expert only) */
#define DT_RT_WINDOW_END 512u      /* this sample closed a window */
#define DT_RT_FILTER 1024u         /* the filter's re-projection held the target below the window's proposal */
/* the flags of a row with nothing to report one by one (it is only counted) */
#define DT_RT_ROUTINE (DT_RT_ACCEPTED | DT_RT_GUARD | DT_RT_FILTER | DT_RT_DECISION | DT_RT_WINDOW_END)

/* The command-continuity contract of a rig and the screened trainee bounds it rests on. */
typedef struct {
    double v_max;      /* largest speed of the command beyond the reference's own (m/s) */
    double a_max;      /* largest acceleration of the authority's share of the command (m/s^2) */
    double step_max;   /* largest per-sample speed of the deviation X_T - X_E accepted (m/s) */
    double d_rate_max; /* largest sustained growth rate of |X_T - X_E| (m/s) */
    double d_band;     /* noise band on |X_T - X_E| above its rate-limited envelope (m) */
    int bridge_samples; /* screened samples bridged by holding the deviation before ω decays */
} dt_rt_contract;

/* The trainee's authority (Eq. 6): omega moves towards target within the contract. */
typedef struct {
    double omega;         /* applied at the last sample */
    double speed;         /* its change at the last sample */
    double target;        /* zeta * action of the decision, or 0 during a fault or takeover */
    double max_authority; /* zeta */
    double rate_limit;    /* largest increase per second (1/s) */
} dt_rt_authority;

/* The deviation screen: the deviation used and its rate-limited envelope. */
typedef struct {
    double d[3];
    double h;
    int bridged;
    int faulted;
    int started;
} dt_rt_screen;

typedef struct {
    double dt;            /* nominal sample interval (s) */
    double stale_timeout; /* longest time without a fresh sample (s) */
    double max_gap;       /* largest forward jump of a time stamp accepted (s) */
    double max_speed;     /* fastest console motion accepted between accepted samples (m/s) */
    double workspace[3];  /* half-widths of the console workspace box (m) */
} dt_rt_watch_config;

typedef struct {
    double last_t; /* -inf before the first sample */
    long long last_fresh_tick;
    double last_x[3];
    int has_last_x;
    long long last_x_tick;
} dt_rt_console;

/* The per-window RMSE budget guard: settings and state. */
typedef struct {
    double rmse_limit;     /* epsilon (m); <= 0: the caller's */
    int reserve_peak;      /* reserve the expert's own recent peak error (desired reference) */
    double reserve_margin; /* relative margin on that reserve */
    int memory;            /* windows of peaks remembered (<= DT_RT_MEMORY_MAX) */
    double budget_margin;  /* fraction of M eps^2 held back, [0, 1) */
    double spent;
    double peak;
    double peaks[DT_RT_MEMORY_MAX];
    int n_peaks;
    int exhausted;
    int ramp_active;
    double ramp_w, ramp_s;
    double ramp_d;  /* the deviation the planned ramp-down runs at (its worst case, m) */
    double d_prev;  /* |X_T - X_E| at the last sample guarded (m) */
    int has_d_prev;
    long long cuts;
    long long infeasible_samples;
} dt_rt_guard;

/* The predictive filter's re-projection inside the window: every `period` samples the window's target is set
 * anew to the largest authority (at most the proposal) whose forecast spend fits the budget left and which the
 * budget guard would still keep `lookahead` samples from now (its ramp-down reserve, dt_rt_filter_bound).  The forecast is an exponential average
 * over about `memory` samples of |D|^2, E.D and |E|^2 (D the deviation fused, E = X_E - X_ref), D taken m(R)
 * times larger with R samples left of M (dt_rt_filter_margin): early in the window a forecast overspend of up to
 * `tolerance` is let through (later re-projections correct it), over its last tenth the full `margin` applies. */
typedef struct {
    int period;        /* samples between re-projections (>= 1) */
    double memory;     /* samples the forecast averages over (>= 1) */
    double margin;     /* relative margin on the forecast deviation, in full over the window's last tenth */
    double tolerance;  /* relative forecast overspend let through at the window's start (none at its end) */
    double hysteresis; /* a rise of the target smaller than this waits (no chattering on the forecast's noise) */
    double peak_growth; /* relative growth of the expert's own peak error (a desired reference) the guard's reserve
                         * is assumed to see later in the window */
    int lookahead;      /* samples ahead at which the target must still pass the guard's check */
    double dd, ed, ee; /* the forecast per sample: |D|^2, E.D, |E|^2 */
    int warm;          /* the averages have taken a sample */
    double bound;      /* the last re-projection's bound on omega (inf before the first) */
    double cap;        /* the last bound found (where the next re-projection starts looking) */
    double pending;    /* the next re-projection's bound, computed in idle time (dt_rt_core_idle) */
    int due, ready;    /* a re-projection is due at the next tick; its bound is computed */
    long long interventions; /* re-projections that held the target below the proposal */
} dt_rt_filter;

/* The whole per-sample core of a station: configuration, every state, the window's accumulators. */
typedef struct {
    /* configuration */
    double dt;
    int window_samples;
    double rmse_limit;
    int desired_reference; /* 1: X_ref is the desired trajectory given per sample; 0: the expert */
    double decision_timeout; /* s into a window without a decision before the target goes to 0 */
    int use_watchdog, use_guard, use_filter;
    dt_rt_filter filter;
    dt_rt_contract contract;
    dt_rt_watch_config watch;
    /* state */
    dt_rt_console expert, trainee;
    dt_rt_screen screen;
    dt_rt_authority authority;
    dt_rt_guard guard;
    double decision_target; /* the window's target (before a fault's override) */
    double proposal;        /* the window's proposal zeta * action (Eq. 6), the target's upper end */
    int decided;            /* a decision was applied for the current window */
    int takeover;           /* the expert took over: the target stays 0 */
    long long tick;
    int sample_in_window;
    double window_sumsq;    /* sum of |X_R - X_ref|^2 over the window so far */
    double window_omega_sum;
    double last_window_rmse;
    double command[3];
    int has_command;
    int stopped;
    /* what the rows of the last dt_rt_tick_rows call held, counted as they were ticked */
    int rows_guard;   /* rows flagged DT_RT_GUARD */
    int rows_filter;  /* rows flagged DT_RT_FILTER */
    int rows_cut;     /* rows flagged either (each counted once) */
    int rows_unusual; /* rows with something to report one by one: a flag outside DT_RT_ROUTINE, a trainee sample
                       * not accepted, or a watchdog event on either console */
} dt_rt_core;

typedef struct {
    double t_expert, t_trainee;
    double x_expert[3], x_trainee[3];
    double x_reference[3]; /* read only with desired_reference */
} dt_rt_in;

typedef struct {
    double command[3]; /* X_R, Eq. (1); the held command when the expert's sample is unusable */
    double omega;
    double deviation[3]; /* the trainee deviation fused (held while bridged) */
    double error_sq;     /* |X_R - X_ref|^2 */
    double expert_info[2], trainee_info[2]; /* the numbers of each watchdog event's message (dt_rt_watch_one) */
    unsigned flags;
    int expert_event, trainee_event; /* DT_RT_* watchdog codes */
} dt_rt_out;

int dt_rt_version(void);

/* One sample of omega towards target within the contract; *delta receives the change. */
double dt_rt_step_authority(double omega, double speed, double target, double d, double dt,
                            const dt_rt_contract *c, double rate_limit, double *delta);
/* Worst-case ramp-down of omega to 0 started now: *T samples (inf if none), deviation d0 + g j. */
void dt_rt_rampdown_bound(double omega, double speed, double d, double dt, const dt_rt_contract *c,
                          double *T, double *d0, double *g);
/* Upper bound of the spend over the first min(n, T) samples of that ramp-down; *T as above. */
double dt_rt_rampdown_spend(double omega, double speed, double d, double n, double dt,
                            const dt_rt_contract *c, double *T);
/* The planned ramp-down from (omega, speed) at deviation d: omega stepped to 0 at the constant worst-case
 * deviation d_hat = d + d_band + g T (T from dt_rt_rampdown_bound), which keeps the contract for every
 * deviation the trainee can reach meanwhile.  Returns its length in samples (inf when T is); *in_window
 * and *total receive sum_j omega_j^2 (d + d_band + g j)^2 over its first min(n, length) samples and over
 * all of them, *d_hat the deviation it runs at.  A ramp longer than DT_RT_PLAN_MAX samples returns T and
 * dt_rt_rampdown_spend's closed-form bound instead (above the plan's spend; constant time). */
double dt_rt_rampdown_plan(double omega, double speed, double d, double n, double dt, const dt_rt_contract *c,
                           double *in_window, double *total, double *d_hat);
/* dt_rt_rampdown_plan over n starts (the block guard's candidates): length[n], in_window[n], total[n]. */
void dt_rt_rampdown_plan_many(int n, const double *omega, const double *speed, const double *d, const double *rest,
                              double dt, const dt_rt_contract *c, double *length, double *in_window, double *total);

double dt_rt_authority_step(dt_rt_authority *a, double dt, double d, const dt_rt_contract *c);
/* n samples of the authority at deviation norms d (NULL: 0); out receives omega per sample. */
void dt_rt_authority_ramp(dt_rt_authority *a, int n, double dt, const double *d, const dt_rt_contract *c,
                          double *out);

/* Screen one deviation; returns 1 if accepted; *changed: the fault began or ended. */
int dt_rt_screen_one(dt_rt_screen *s, const dt_rt_contract *c, double dt, const double dev[3], int usable,
                     int at_rest, int *changed);

/* Watchdog rules on one console sample; returns a DT_RT_* event code (0: usable).  info[0..1] carry
 * the numbers of the event's message (times, distances). */
int dt_rt_watch_one(dt_rt_console *con, const dt_rt_watch_config *cfg, double t, const double x[3],
                    long long tick, double info[2]);

void dt_rt_guard_reset(dt_rt_guard *g);
void dt_rt_guard_new_window(dt_rt_guard *g);
/* Continue the guard's ramp-down (then 0 to the window's end) over out[j..n); returns where it let go. */
int dt_rt_guard_continue(dt_rt_guard *g, double *out, int j, int n, double dt, const dt_rt_contract *c);
/* The guard's rule on one sample: the authority the window's budget allows. */
double dt_rt_guard_one(dt_rt_guard *g, double omega, const double xe[3], const double xt[3],
                       const double xref[3], int k0, int M, double eps, double dt, const dt_rt_contract *c,
                       double omega_prev, double speed_prev);

/* guard_one over n rows of fixed proposals omega[n], each sample's previous omega being the one guarded before
 * it (omega_prev, speed_prev before the first); window_opened: the window starting at k0 == 0 is already
 * open (its peaks were rolled), as when the block form hands over mid-block. */
void dt_rt_guard_rows(dt_rt_guard *g, int n, const double *omega, const double *xe, const double *xt,
                      const double *xref, int k0, int M, double eps, double dt, const dt_rt_contract *c,
                      double omega_prev, double speed_prev, int window_opened, double *out);

/* The loop's authority stage over n rows (screen, step, guard when g != NULL, adopt) and fusion: omega[n],
 * used[n*3] (the deviation fused), command[n*3] (X_R, Eq. 1; may be NULL), flags[n] (DT_RT_ACCEPTED,
 * _FAULT_*, _GUARD). */
void dt_rt_fuse_rows(int n, const double *xe, const double *dev, const unsigned char *usable,
                     const double *xref, int i0, int M, double eps, double dt, const dt_rt_contract *c,
                     dt_rt_authority *a, dt_rt_screen *s, dt_rt_guard *g, double decision_target,
                     double *omega, double *used, double *command, unsigned *flags);

/* The station's core: defaults (the settings table below); reset; decisions; one tick; a block of ticks. */
void dt_rt_core_defaults(dt_rt_core *core);
void dt_rt_core_reset(dt_rt_core *core, double initial_omega);
/* The window's decision: proposal = target = zeta*action (Eq. 6, clipped); ignored (returns 0) if not finite. */
int dt_rt_core_decide(dt_rt_core *core, double action);
/* The window's decision as the layers above the core made it: the proposal zeta*action and the target they allowed
 * at the window's start (each clipped to [0, zeta], the target to at most the proposal); ignored (returns 0) if
 * either is not finite. */
int dt_rt_core_decide_target(dt_rt_core *core, double proposal, double target);
/* Expert takeover: omega ramps to 0 within the contract for the rest of the session. */
void dt_rt_core_takeover(dt_rt_core *core);
void dt_rt_tick(dt_rt_core *core, const dt_rt_in *in, dt_rt_out *out);
/* The re-projection's bound on omega for the rest of the current window (see dt_rt_filter), from the core's state:
 * the budget spent so far, the samples left, the forecast, the guard's reserve. */
double dt_rt_filter_bound(const dt_rt_core *core);
/* The re-projection's factor on the forecast deviation with R samples left of M (see dt_rt_filter). */
double dt_rt_filter_margin(const dt_rt_filter *f, double R, double M);

/* The period's idle work, after a tick's command went out: the filter's next re-projection, when one is due at the
 * next tick (else nothing).  A station calls it once per period after its I/O; a tick whose re-projection was not
 * prepared computes it itself.  No allocation, no system call. */
void dt_rt_core_idle(dt_rt_core *core);

/* dt_rt_tick over n rows (the block entry point), each followed by dt_rt_core_idle: returns the rows ticked, which
 * ends after the first row that stopped the core (flags DT_RT_STOPPED) or at n.  A window's end inside the block is the caller's to respect:
 * the core starts the next window's sums but takes no decision (the last one holds).  The core's rows_* counters
 * then hold what those rows were (guard cuts, filter holds, rows to report one by one). */
int dt_rt_tick_rows(dt_rt_core *core, int n, const dt_rt_in *in, dt_rt_out *out);

/* The input rows of a block from its columns: n times, trainee times (n each), positions (n x 3 each, row-major)
 * and the desired trajectory's (NULL: x_reference is left as it is).  A plain copy, what the binding's rows need. */
void dt_rt_fill_in(int n, const double *t_expert, const double *x_expert, const double *t_trainee,
                   const double *x_trainee, const double *x_reference, dt_rt_in *in);

/* What a block's window sums read from its output rows: sq[j] = |command_j - ref_j|^2 (ref: n x 3, row-major),
 * summed in numpy einsum's order, (d0² + d2²) + d1², so that the session's sums are the numpy form's to the
 * bit; and, for n > 1, steps[j] = |omega_{j+1} - omega_j| (n - 1 of them). */
void dt_rt_rows_errors(int n, const dt_rt_out *out, const double *ref, double *sq, double *steps);

/* The screen of a trainee deviation path (n rows of 3) from a fresh state, the authority away from rest: the
 * index of the first sample it would bridge, or n when it accepts every one (a drawn trainee the rig takes). */
int dt_rt_screen_clean(const dt_rt_contract *c, double dt, int n, const double *dev);
/* dt_rt_watch_one over n samples of one console (t[n], x[n*3]) from tick tick0 on: codes[n], info[n*2]. */
void dt_rt_watch_rows(dt_rt_console *con, const dt_rt_watch_config *cfg, int n, const double *t, const double *x,
                      long long tick0, int *codes, double *info);

/* The settings' defaults (the paper's rig), the one table of them in C; tests hold them equal to Python's
 * shared_control.settings.Settings, ContinuityConfig, WatchdogConfig and RmseBudgetGuard defaults. */
#define DT_RT_DEFAULT_DT 1e-3               /* sample period (s): 1 kHz */
#define DT_RT_DEFAULT_WINDOW 1.0            /* decision window (s) */
#define DT_RT_DEFAULT_RMSE_LIMIT 0.002      /* epsilon (m): 0.2 cm */
#define DT_RT_DEFAULT_MAX_AUTHORITY 1.0     /* zeta */
#define DT_RT_DEFAULT_RATE_LIMIT 1.0        /* largest increase of omega per second (1/s) */
#define DT_RT_DEFAULT_DECISION_TIMEOUT 0.1  /* s into a window without a decision: the expert alone */
#define DT_RT_DEFAULT_SERVER_TIMEOUT 5.0    /* s without an authentic datagram from the server: expert only */
#define DT_RT_DEFAULT_WORKSPACE 0.12        /* half-width of the console workspace box, each axis (m) */
#define DT_RT_DEFAULT_V_MAX 0.25
#define DT_RT_DEFAULT_A_MAX 10.0
#define DT_RT_DEFAULT_STEP_MAX 0.15
#define DT_RT_DEFAULT_D_RATE_MAX 0.075
#define DT_RT_DEFAULT_D_BAND 5e-4
#define DT_RT_DEFAULT_BRIDGE_SAMPLES 5
#define DT_RT_DEFAULT_STALE_TIMEOUT 0.005
#define DT_RT_DEFAULT_MAX_GAP 0.05
#define DT_RT_DEFAULT_MAX_SPEED 2.0
#define DT_RT_DEFAULT_RESERVE_MARGIN 0.5
#define DT_RT_DEFAULT_MEMORY 5
#define DT_RT_DEFAULT_REPROJECT_PERIOD 10    /* samples between the filter's re-projections (10 ms at 1 kHz) */
#define DT_RT_DEFAULT_REPROJECT_MEMORY 25.0  /* samples the re-projection's forecast averages over */
#define DT_RT_DEFAULT_REPROJECT_MARGIN 0.2   /* relative margin on its forecast deviation (the window's end) */
#define DT_RT_DEFAULT_REPROJECT_TOLERANCE 0.6 /* relative forecast overspend let through at the window's start */
#define DT_RT_DEFAULT_REPROJECT_HYSTERESIS 0.02 /* smallest rise of the target taken */
#define DT_RT_DEFAULT_REPROJECT_PEAK_GROWTH 0.5 /* growth of the expert's own peak error assumed within a window */
#define DT_RT_DEFAULT_REPROJECT_LOOKAHEAD 100  /* samples ahead the target must pass the guard's check (0.1 s) */

#ifdef __cplusplus
}
#endif
#endif
