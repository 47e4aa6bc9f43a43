/* dualtrain-station: the 1 kHz loop of a dual-user training station, on the real-time core.
 *
 * Every period: wait for the deadline (clock_nanosleep to a margin before it, then spin; or not at all with
 * --pace none; or, with --pace lockstep, only at each window's start, for the server's decision), read both
 * consoles from the source, run dt_rt_tick (screening, authority, budget guard, fusion), send the command to
 * the robot sink, log the sample.  Before the loop, the handshake with the server (HELLO, its CHALLENGE, ANSWER)
 * gives the session its own keys.  Every `batch` samples a TELEMETRY datagram goes to the server; DECISION datagrams from it are opened (authenticated, fresh, for this session) and
 * applied at their window, each acknowledged.  No decision in time -> the core's timeout: expert only for the
 * rest of the window; the server silent for longer than --server-timeout -> expert only to the end; a REFUSE
 * from the server at the handshake (it will not decide on these settings) ends the session with its reason.  Every setting of
 * the rig's block is a flag (dualtrain station --rig FILE passes a rig profile's); HELLO carries them all.
 * Prints a JSON summary on stdout.  Run with --help for the options.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <sched.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "dualtrain_proto.h"
#include "dualtrain_rt.h"
#include "dualtrain_station.h"

#define HIST_BINS 10000 /* lateness histogram, 1 us bins up to 10 ms */
#define LAT_BINS 100000 /* decision latency histogram: ticks into the window at which it was applied */
#define MAX_WINDOW_SAMPLES 1000000

enum { PACE_NONE, PACE_REALTIME, PACE_LOCKSTEP };
static const char *PACE_NAMES[] = {"none", "realtime", "lockstep"};

typedef struct {
    const char *source, *server, *key_file, *sink, *log, *columns, *units; /* columns, units: a replay's */
    double seconds, deviation, omega, spin_us;
    double seed, batch;
    int rt, pace; /* PACE_NONE, PACE_REALTIME, PACE_LOCKSTEP */
    /* the settings block */
    double dt, window, eps, zeta, rate_limit, decision_timeout, server_timeout, workspace[3];
    double v_max, a_max, step_max, d_rate_max, d_band, bridge_samples;
    /* the predictive filter's re-projection inside the window (on the server's decision) */
    double reproject_period, reproject_memory, reproject_margin, reproject_tolerance, reproject_hysteresis;
    double reproject_peak_growth, reproject_lookahead;
} options;

/* The numeric flags: name, range, where the value goes, and what it is (the settings' ranges are Python's
 * shared_control.settings.SETTING_RANGES and continuity.CONTRACT_RANGES; a test holds them equal). */
typedef struct {
    const char *flag;
    double lo, hi;
    size_t at;
    const char *what;
} number_flag;

#define AT(f) offsetof(options, f)
static const number_flag NUMBERS[] = {
    {"--dt", 1e-5, 1.0, AT(dt), "sample period (s)"},
    {"--window", 1e-4, 1000.0, AT(window), "decision window (s)"},
    {"--eps", 1e-7, 1.0, AT(eps), "RMSE limit epsilon (m)"},
    {"--zeta", 0.0, 1.0, AT(zeta), "largest authority zeta"},
    {"--rate-limit", 1e-3, 1e3, AT(rate_limit), "largest increase of omega per second (1/s)"},
    {"--v-max", 1e-6, 100.0, AT(v_max), "contract: command speed beyond the reference's (m/s)"},
    {"--a-max", 1e-6, 1e6, AT(a_max), "contract: acceleration of the authority's share (m/s^2)"},
    {"--step-max", 1e-6, 100.0, AT(step_max), "contract: fastest accepted step of the deviation (m/s)"},
    {"--d-rate-max", 1e-6, 100.0, AT(d_rate_max), "contract: fastest accepted growth of the deviation (m/s)"},
    {"--d-band", 0.0, 1.0, AT(d_band), "contract: noise band on the deviation (m)"},
    {"--bridge-samples", 0.0, 1e6, AT(bridge_samples), "contract: screened samples bridged before omega decays"},
    {"--decision-timeout", 0.0, 1000.0, AT(decision_timeout), "no decision this long into a window: expert only (s)"},
    {"--server-timeout", 1e-2, 3600.0, AT(server_timeout), "server silent this long: expert only to the end (s)"},
    {"--reproject-period", 0.0, 1e6, AT(reproject_period), "filter: samples between re-projections in a window (0 off)"},
    {"--reproject-memory", 1.0, 1e6, AT(reproject_memory), "filter: samples its forecast averages over"},
    {"--reproject-margin", 0.0, 10.0, AT(reproject_margin), "filter: margin on the forecast deviation (window end)"},
    {"--reproject-tolerance", 0.0, 10.0, AT(reproject_tolerance), "filter: forecast overspend let through (start)"},
    {"--reproject-hysteresis", 0.0, 1.0, AT(reproject_hysteresis), "filter: smallest rise of the target taken"},
    {"--reproject-peak-growth", 0.0, 10.0, AT(reproject_peak_growth), "filter: room for the expert's peak to grow"},
    {"--reproject-lookahead", 0.0, 1e6, AT(reproject_lookahead), "filter: samples ahead the guard must still pass"},
    {"--seconds", 1e-3, 864000.0, AT(seconds), "length of the synthetic stream (s)"},
    {"--deviation", 0.0, 0.1, AT(deviation), "synthetic trainee's rms deviation (m)"},
    {"--seed", 0.0, 4294967295.0, AT(seed), "synthetic stream's seed"},
    {"--omega", 0.0, 1.0, AT(omega), "no server: the same decision (target zeta*W) every window"},
    {"--batch", 1.0, DT_PROTO_MAX_BATCH, AT(batch), "samples per telemetry datagram"},
    {"--spin-us", 0.0, 100000.0, AT(spin_us), "sleep to this long before each deadline, then spin (us)"},
};
#define N_NUMBERS (sizeof NUMBERS / sizeof NUMBERS[0])

static double *slot(options *o, size_t at) { return (double *)((char *)o + at); }

static int fail(const char *what, const char *detail) {
    fprintf(stderr, "dualtrain-station: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    return 2;
}

static void usage(const options *d) {
    size_t k;
    printf("usage: dualtrain-station [options]\n"
           "  --source synthetic | replay:FILE.csv   the consoles (default synthetic); a recording is read as\n"
           "                       dualtrain's commands read it (planar files get z = 0) and resampled to --dt\n"
           "  --columns MAP        a replay's names for our columns, e.g. t=time,expert_x=ex\n"
           "  --units m|cm|mm      a replay's units, for a file that declares none\n"
           "  --server HOST:PORT   the window-rate server (protocol v%d); needs --key\n"
           "  --key FILE           the long-term key file (64 hex digits, mode 0600)\n"
           "  --sink none | file:PATH | udp:HOST:PORT   the robot's commands (default none)\n"
           "  --log FILE           per-sample log (CSV), written as the session runs; never replaced\n"
           "  --workspace X,Y,Z    half-widths of the consoles' workspace box (m), each in [0.0001, 10] "
           "(default %g,%g,%g)\n"
           "  --pace realtime | none | lockstep   wait for each period's deadline; run as fast as it goes (the\n"
           "                       same loop and log, no sleeping); or as fast as it goes but, with a server, wait at\n"
           "                       each window's start for its decision (at most --server-timeout): a replay decided\n"
           "                       by the server faster than real time (default realtime)\n"
           "  --rt                 SCHED_FIFO and mlockall; reported and skipped when not permitted\n",
           DT_PROTO_VERSION, d->workspace[0], d->workspace[1], d->workspace[2]);
    for (k = 0; k < N_NUMBERS; k++) {
        double v = *slot((options *)d, NUMBERS[k].at);
        printf("  %-20s %s, in [%g, %g]", NUMBERS[k].flag, NUMBERS[k].what, NUMBERS[k].lo, NUMBERS[k].hi);
        if (v >= NUMBERS[k].lo) printf(" (default %g)\n", v);
        else printf(" (no default: give it or --server)\n");
    }
}

static void defaults(options *o) {
    dt_rt_core c;
    memset(o, 0, sizeof *o);
    dt_rt_core_defaults(&c); /* the core's settings table is the one source of the defaults */
    o->source = "synthetic";
    o->sink = "none";
    o->seconds = 10.0, o->deviation = 0.002, o->omega = -1.0, o->spin_us = 400.0;
    o->batch = DT_PROTO_MAX_BATCH, o->pace = PACE_REALTIME;
    o->dt = c.dt, o->window = DT_RT_DEFAULT_WINDOW, o->eps = c.rmse_limit, o->zeta = c.authority.max_authority;
    o->rate_limit = c.authority.rate_limit, o->decision_timeout = c.decision_timeout;
    o->server_timeout = DT_RT_DEFAULT_SERVER_TIMEOUT;
    memcpy(o->workspace, c.watch.workspace, sizeof o->workspace);
    o->v_max = c.contract.v_max, o->a_max = c.contract.a_max, o->step_max = c.contract.step_max;
    o->d_rate_max = c.contract.d_rate_max, o->d_band = c.contract.d_band;
    o->bridge_samples = c.contract.bridge_samples;
    o->reproject_period = c.filter.period, o->reproject_memory = c.filter.memory;
    o->reproject_margin = c.filter.margin, o->reproject_tolerance = c.filter.tolerance;
    o->reproject_hysteresis = c.filter.hysteresis, o->reproject_peak_growth = c.filter.peak_growth;
    o->reproject_lookahead = c.filter.lookahead;
}

static int number(const char *name, const char *text, double lo, double hi, double *out) {
    char *end;
    double v = strtod(text, &end);
    if (end == text || *end || !isfinite(v) || v < lo || v > hi) {
        fprintf(stderr, "dualtrain-station: %s must be a number in [%g, %g], got %s\n", name, lo, hi, text);
        return 0;
    }
    *out = v;
    return 1;
}

static int workspace(const char *text, double box[3]) {
    char buf[128], *tok, *save;
    int k = 0;
    if (strlen(text) >= sizeof buf) return fail("--workspace must be X,Y,Z or one half-width (m), got", text), 0;
    strcpy(buf, text);
    for (tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        if (k == 3) return fail("--workspace must be X,Y,Z or one half-width (m), got", text), 0;
        if (!number("--workspace", tok, 1e-4, 10.0, &box[k++])) return 0;
    }
    if (k == 1) box[1] = box[2] = box[0]; /* one half-width for all three axes */
    else if (k != 3) return fail("--workspace must be X,Y,Z or one half-width (m), got", text), 0;
    return 1;
}

/* One option (flag and value); returns 1, or 0 after saying what is wrong. */
static int option(options *o, const char *a, const char *val) {
    size_t k;
    for (k = 0; k < N_NUMBERS; k++)
        if (!strcmp(a, NUMBERS[k].flag)) return number(a, val, NUMBERS[k].lo, NUMBERS[k].hi, slot(o, NUMBERS[k].at));
    if (!strcmp(a, "--source")) o->source = val;
    else if (!strcmp(a, "--server")) o->server = val;
    else if (!strcmp(a, "--key")) o->key_file = val;
    else if (!strcmp(a, "--sink")) o->sink = val;
    else if (!strcmp(a, "--log")) o->log = val;
    else if (!strcmp(a, "--columns")) {
        char why[512];
        if (dt_replay_check_columns(val, why, sizeof why)) return fail("--columns", why), 0;
        o->columns = val;
    } else if (!strcmp(a, "--units") && (!strcmp(val, "m") || !strcmp(val, "cm") || !strcmp(val, "mm")))
        o->units = val;
    else if (!strcmp(a, "--units")) return fail("--units must be m, cm or mm, got", val), 0;
    else if (!strcmp(a, "--workspace")) return workspace(val, o->workspace);
    else if (!strcmp(a, "--pace") && !strcmp(val, "realtime")) o->pace = PACE_REALTIME;
    else if (!strcmp(a, "--pace") && !strcmp(val, "none")) o->pace = PACE_NONE;
    else if (!strcmp(a, "--pace") && !strcmp(val, "lockstep")) o->pace = PACE_LOCKSTEP;
    else if (!strcmp(a, "--pace")) return fail("--pace must be realtime, none or lockstep, got", val), 0;
    else return fail("unknown option (--help lists them)", a), 0;
    return 1;
}

static int parse(int argc, char **argv, options *o) {
    int i;
    defaults(o);
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(o);
            exit(0);
        } else if (!strcmp(a, "--rt")) {
            o->rt = 1;
        } else if (i + 1 >= argc) {
            return fail("missing value after", a), 0;
        } else if (!option(o, a, argv[++i])) {
            return 0;
        }
    }
    if (o->window < o->dt || o->window / o->dt > MAX_WINDOW_SAMPLES) {
        fprintf(stderr, "dualtrain-station: --window (%g s) must hold between 1 and %d samples of --dt (%g s)\n",
                o->window, MAX_WINDOW_SAMPLES, o->dt);
        return 0;
    }
    if (!(o->step_max < o->v_max)) return fail("--step-max must be below --v-max (the authority needs the rest)",
                                               NULL), 0;
    if (o->bridge_samples != floor(o->bridge_samples)) return fail("--bridge-samples must be an integer", NULL), 0;
    if (o->reproject_period != floor(o->reproject_period) || o->reproject_lookahead != floor(o->reproject_lookahead))
        return fail("--reproject-period and --reproject-lookahead must be integers", NULL), 0;
    if (o->server && !o->key_file) return fail("--server needs --key FILE", NULL), 0;
    if (!o->server && o->omega < 0.0) return fail("give --server HOST:PORT (with --key) or --omega W", NULL), 0;
    return 1;
}

/* The key file: a regular file, owner-only, of the one grammar dt_proto_parse_key reads (64 hex digits and at most
 * a line end); opened without blocking, so that a FIFO in its place is refused, not waited on. */
static int read_key(const char *path, uint8_t key[32]) {
    struct stat st;
    char text[68];
    ssize_t n;
    int fd = open(path, O_RDONLY | O_NONBLOCK);
    if (fd < 0) return fail("cannot read the key file", strerror(errno)), 0;
    if (fstat(fd, &st) != 0 || !S_ISREG(st.st_mode))
        return close(fd), fail("the key file is not a regular file", path), 0;
    if (st.st_mode & 077)
        return close(fd), fail("the key file is accessible to group or others; chmod 600 it", path), 0;
    n = read(fd, text, sizeof text);
    close(fd);
    if (n < 0 || !dt_proto_parse_key(text, (size_t)n, key))
        return fail("the key file must hold 64 hex digits and at most a line end", path), 0;
    return 1;
}

static int connect_udp(const char *host_port) {
    char host[256];
    const char *colon = strrchr(host_port, ':');
    struct addrinfo hints, *res = NULL;
    int fd;
    if (!colon || colon == host_port || (size_t)(colon - host_port) >= sizeof host) return -1;
    memcpy(host, host_port, (size_t)(colon - host_port));
    host[colon - host_port] = '\0';
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_INET; /* the server listens on IPv4: "localhost" must not resolve to a ::1 anyone can bind */
    hints.ai_socktype = SOCK_DGRAM;
    if (getaddrinfo(host, colon + 1, &hints, &res) != 0) return -1;
    fd = socket(res->ai_family, SOCK_DGRAM, 0);
    if (fd >= 0 && connect(fd, res->ai_addr, res->ai_addrlen) != 0) {
        close(fd);
        fd = -1;
    }
    freeaddrinfo(res);
    if (fd >= 0) fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
    return fd;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void add_ns(struct timespec *t, long ns) {
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {
        t->tv_nsec -= 1000000000L;
        t->tv_sec++;
    }
    while (t->tv_nsec < 0) {
        t->tv_nsec += 1000000000L;
        t->tv_sec--;
    }
}

static double late_us(const struct timespec *deadline) {
    struct timespec n;
    clock_gettime(CLOCK_MONOTONIC, &n);
    return (double)(n.tv_sec - deadline->tv_sec) * 1e6 + (double)(n.tv_nsec - deadline->tv_nsec) / 1e3;
}

/* Sleep to spin_ns before the deadline, then spin to it: the VM's timer slack is far above 50 us. */
static void wait_until(const struct timespec *deadline, long spin_ns) {
    struct timespec early = *deadline;
    add_ns(&early, -spin_ns);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &early, NULL) == EINTR) {
    }
    while (late_us(deadline) < 0.0) {
    }
}

/* ---- the station's state and its steps ------------------------------------------------------------- */

typedef struct {
    long sent, send_errors, decisions, applied, expired, refused, duplicates;
    long dropped[DT_PROTO_REASONS];
    uint64_t seq;
} net_stats;

enum { ENDED, SILENT, SOURCE_FAILED, EXPERT_FAULT, REFUSED };
static const char *STOP_NAMES[] = {"consoles ended", "server silent", "source failed", "expert fault",
                                   "refused by the server"};

typedef struct {
    options o;
    dt_device dev;
    dt_sink sink;
    dt_rt_core core;
    dt_station_sample s;
    dt_rt_out out;
    FILE *log;
    int fd, M, silent, have_pending, stop_reason, bound; /* bound: the handshake gave the session its keys */
    uint8_t key[32], hello_key[32], challenge_key[32], up[32], down[32]; /* the long-term key and its derived ones */
    uint8_t hello_payload[DT_PROTO_HELLO_BYTES], challenge_payload[DT_PROTO_CHALLENGE_BYTES];
    uint64_t session;
    net_stats ns;
    dt_proto_replay replay; /* the server's session datagrams */
    dt_proto_telemetry tel;
    dt_proto_hello hello;
    dt_proto_decision pending;
    char refusal[DT_PROTO_REASON_BYTES];
    long tick, windows, violations, over_1ms, timeouts, filter_samples, guard_samples;
    long long applied_window;
    double omega_sum, worst_late, last_heard, t_start, spent_telemetry, worst_rmse;
    double omega_sum_decided; /* over the ticks from the first window a decision was applied in */
    uint8_t last_telemetry[DT_PROTO_MAX_DATAGRAM]; /* the last TELEMETRY payload (lockstep re-sends it) */
    uint32_t last_telemetry_bytes;
    long ticks_decided;
    long hist[HIST_BINS + 1], lat_hist[LAT_BINS + 1];
} station;

static void send_sealed(station *st, const uint8_t key[32], int kind, const uint8_t *payload, uint32_t n) {
    uint8_t dg[DT_PROTO_MAX_DATAGRAM];
    size_t len = dt_proto_seal(dg, sizeof dg, kind, st->session, ++st->ns.seq, payload, n, key);
    if (len && send(st->fd, dg, len, MSG_DONTWAIT) == (ssize_t)len) st->ns.sent++;
    else st->ns.send_errors++;
}

/* A session datagram (the station's direction: K_up). */
static void send_msg(station *st, int kind, const uint8_t *payload, uint32_t n) {
    send_sealed(st, st->up, kind, payload, n);
}

/* The consoles, the robot, the log and the server's socket; returns 0, or 2 after saying what failed. */
static int open_io(station *st) {
    options *o = &st->o;
    int replay = !strncmp(o->source, "replay:", 7), rc;
    if (!replay && strcmp(o->source, "synthetic"))
        return fail("--source must be synthetic or replay:FILE.csv, got", o->source);
    if (!replay && (o->columns || o->units)) return fail("--columns and --units are for --source replay:FILE", NULL);
    if (replay) rc = dt_device_open_replay(&st->dev, o->source + 7, o->dt, o->columns, o->units);
    else rc = dt_device_open_synthetic(&st->dev, o->dt, o->seconds, o->deviation, (unsigned)o->seed);
    if (rc) return fail("cannot open the source", st->dev.err);
    if (replay && fabs(st->dev.rate_hz * o->dt - 1.0) > 1e-6)
        fprintf(stderr, "dualtrain-station: note: %s was recorded at %.6g Hz and runs resampled to %.6g Hz (--dt %.6g "
                "runs it at its own rate)\n", o->source + 7, st->dev.rate_hz, 1.0 / o->dt, 1.0 / st->dev.rate_hz);
    if (!strcmp(o->sink, "none")) dt_sink_open_none(&st->sink), rc = 0;
    else if (!strncmp(o->sink, "file:", 5)) rc = dt_sink_open_file(&st->sink, o->sink + 5);
    else if (!strncmp(o->sink, "udp:", 4)) rc = dt_sink_open_udp(&st->sink, o->sink + 4);
    else return fail("--sink must be none, file:PATH or udp:HOST:PORT, got", o->sink);
    if (rc) return fail("cannot open the sink", st->sink.err);
    if (o->log) {
        int lfd = open(o->log, O_WRONLY | O_CREAT | O_EXCL, 0644); /* never replaces a log */
        if (lfd < 0 || !(st->log = fdopen(lfd, "w"))) return fail("cannot create the log (it may exist)", o->log);
        setvbuf(st->log, NULL, _IOFBF, 1 << 20);
        fprintf(st->log, "tick,t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z,reference_x,reference_y,"
                         "reference_z,command_x,command_y,command_z,omega,flags\n");
    }
    st->fd = -1;
    if (o->server) {
        int ur = open("/dev/urandom", O_RDONLY), fresh;
        if (!read_key(o->key_file, st->key)) return ur >= 0 ? close(ur), 2 : 2;
        fresh = ur >= 0 && read(ur, &st->session, sizeof st->session) == (ssize_t)sizeof st->session;
        if (ur >= 0) close(ur);
        if (!fresh) return fail("cannot read /dev/urandom for the session id and nonce", strerror(errno));
        dt_proto_handshake_keys(st->key, st->hello_key, st->challenge_key);
        if ((st->fd = connect_udp(o->server)) < 0) return fail("cannot reach the server address", o->server);
    }
    return 0;
}

/* The core and the HELLO from the settings block of the options. */
static void configure(station *st) {
    const options *o = &st->o;
    dt_rt_core *c = &st->core;
    dt_proto_hello *h = &st->hello;
    dt_rt_core_defaults(c);
    st->M = (int)floor(o->window / o->dt + 0.5);
    c->dt = c->watch.dt = o->dt;
    c->window_samples = st->M;
    c->rmse_limit = o->eps;
    c->authority.max_authority = o->zeta;
    c->authority.rate_limit = o->rate_limit;
    c->decision_timeout = o->decision_timeout;
    c->contract.v_max = o->v_max, c->contract.a_max = o->a_max, c->contract.step_max = o->step_max;
    c->contract.d_rate_max = o->d_rate_max, c->contract.d_band = o->d_band;
    c->contract.bridge_samples = (int)o->bridge_samples;
    memcpy(c->watch.workspace, o->workspace, sizeof c->watch.workspace);
    c->use_filter = o->reproject_period > 0; /* the filter's re-projection inside each window, on the decision */
    c->filter.period = (int)o->reproject_period, c->filter.memory = o->reproject_memory;
    c->filter.margin = o->reproject_margin, c->filter.tolerance = o->reproject_tolerance;
    c->filter.hysteresis = o->reproject_hysteresis, c->filter.peak_growth = o->reproject_peak_growth;
    c->filter.lookahead = (int)o->reproject_lookahead;
    dt_rt_core_reset(c, 0.0);
    memset(h, 0, sizeof *h); /* the nonce is drawn by new_nonce, before the handshake */
    h->dt = o->dt, h->window_samples = (uint32_t)st->M, h->rmse_limit = o->eps, h->max_authority = o->zeta;
    h->rate_limit = o->rate_limit, h->batch = (uint32_t)o->batch;
    h->v_max = o->v_max, h->a_max = o->a_max, h->step_max = o->step_max, h->d_rate_max = o->d_rate_max;
    h->d_band = o->d_band, h->bridge_samples = (uint32_t)o->bridge_samples;
    memcpy(h->workspace, o->workspace, sizeof h->workspace);
    h->decision_timeout = o->decision_timeout, h->server_timeout = o->server_timeout;
}

static void send_hello(station *st) {
    send_sealed(st, st->hello_key, DT_PROTO_HELLO, st->hello_payload, DT_PROTO_HELLO_BYTES);
}

/* ANSWER: the HELLO's and the CHALLENGE's payloads under K_up, which only a holder of the long-term key derives. */
static void send_answer(station *st) {
    uint8_t payload[DT_PROTO_HELLO_BYTES + DT_PROTO_CHALLENGE_BYTES];
    memcpy(payload, st->hello_payload, DT_PROTO_HELLO_BYTES);
    memcpy(payload + DT_PROTO_HELLO_BYTES, st->challenge_payload, DT_PROTO_CHALLENGE_BYTES);
    send_msg(st, DT_PROTO_ANSWER, payload, sizeof payload);
}

/* A fresh nonce for the HELLO (at start, and when a handshake must start over); 0 when there is no random source. */
static int new_nonce(station *st) {
    int ur = open("/dev/urandom", O_RDONLY), ok;
    ok = ur >= 0 && read(ur, st->hello.nonce, DT_PROTO_NONCE_BYTES) == DT_PROTO_NONCE_BYTES;
    if (ur >= 0) close(ur);
    dt_proto_put_hello(st->hello_payload, &st->hello);
    memset(&st->replay, 0, sizeof st->replay); /* the next session keys' numbering starts afresh */
    return ok;
}

enum { HEARD_NOTHING, HEARD_CHALLENGE, HEARD_ACCEPT, HEARD_REFUSE };

/* One handshake datagram from the server: a CHALLENGE or a REFUSE for this HELLO (under K_challenge, echoing its
 * nonce), or, once challenged, the ACCEPT of the session (under K_down, echoing the server's nonce). */
static int heard(station *st, const uint8_t *rx, size_t n, int challenged) {
    dt_proto_header h;
    const uint8_t *p;
    dt_proto_challenge c;
    dt_proto_refuse r;
    dt_proto_replay fresh = {0, 0}; /* a reply is tied to this HELLO by its echoed nonce, not by a number */
    int v, accept = n > 3 && rx[3] == DT_PROTO_ACCEPT;
    if (accept && challenged) {
        v = dt_proto_open(rx, n, st->down, st->session, 1u << DT_PROTO_ACCEPT, &st->replay, &h, &p);
        if (v == DT_PROTO_OK && !memcmp(p, st->challenge_payload + DT_PROTO_NONCE_BYTES, DT_PROTO_NONCE_BYTES))
            return HEARD_ACCEPT;
    } else {
        v = dt_proto_open(rx, n, st->challenge_key, st->session, 1u << DT_PROTO_CHALLENGE | 1u << DT_PROTO_REFUSE,
                          &fresh, &h, &p);
        if (v == DT_PROTO_OK && h.kind == DT_PROTO_REFUSE && dt_proto_get_refuse(p, h.payload_bytes, &r) == 0 &&
            !memcmp(r.echo, st->hello.nonce, DT_PROTO_NONCE_BYTES)) {
            memcpy(st->refusal, r.reason, sizeof st->refusal);
            return HEARD_REFUSE;
        }
        if (v == DT_PROTO_OK && !challenged && h.kind == DT_PROTO_CHALLENGE &&
            dt_proto_get_challenge(p, h.payload_bytes, &c) == 0 && !memcmp(c.echo, st->hello.nonce, DT_PROTO_NONCE_BYTES)) {
            memcpy(st->challenge_payload, p, DT_PROTO_CHALLENGE_BYTES);
            dt_proto_session_keys(st->key, st->hello_payload, st->challenge_payload, st->up, st->down);
            return HEARD_CHALLENGE;
        }
    }
    st->ns.dropped[v != DT_PROTO_OK ? v : DT_PROTO_REPLAYED]++; /* (authentic but for another HELLO: an old one) */
    return HEARD_NOTHING;
}

/* Everything the server sent since the last look, at most 256 datagrams. */
static int hear(station *st, int challenged) {
    uint8_t rx[2048];
    int reads;
    for (reads = 0; reads < 256; reads++) {
        ssize_t n = recv(st->fd, rx, sizeof rx, MSG_DONTWAIT);
        int what;
        if (n < 0 && errno == ECONNREFUSED) continue; /* a pending ICMP error, reported once before the data */
        if (n < 0) return HEARD_NOTHING;
        if ((what = heard(st, rx, (size_t)n, challenged)) != HEARD_NOTHING) return what;
    }
    return HEARD_NOTHING;
}

/* The handshake, before the loop: HELLO every 100 ms until the server challenges (then ANSWER every 100 ms until
 * its ACCEPT) or refuses, for at most a window and --server-timeout.  A CHALLENGE unconfirmed for 3/4 of its
 * lifetime (its ANSWERs lost) starts the handshake over with a new nonce.  No session -> expert only, as with a
 * server gone silent. */
static void handshake(station *st) {
    double start = now_s(), sent = -1.0, challenged_at = 0.0;
    int challenged = 0, what;
    while (now_s() - start < st->o.window + st->o.server_timeout) {
        struct pollfd p = {st->fd, POLLIN, 0};
        if (challenged && now_s() - challenged_at > 0.75 * DT_PROTO_CHALLENGE_LIFETIME_S) {
            if (!new_nonce(st)) break;
            challenged = 0, sent = -1.0;
        }
        if (now_s() - sent >= 0.1) {
            if (challenged) send_answer(st);
            else send_hello(st);
            sent = now_s();
        }
        (void)poll(&p, 1, 5);
        what = hear(st, challenged);
        if (what == HEARD_REFUSE) {
            st->stop_reason = REFUSED;
            return;
        }
        if (what == HEARD_ACCEPT) {
            st->bound = 1;
            st->last_heard = now_s();
            return;
        }
        if (what == HEARD_CHALLENGE) {
            challenged = 1, challenged_at = now_s();
            send_answer(st);
            sent = now_s();
        }
    }
    st->silent = 1;
    dt_rt_core_takeover(&st->core);
}

/* A DECISION opened: applied at its window, or refused/expired/repeated; acknowledged either way. */
static void take_decision(station *st, const dt_proto_header *h, const dt_proto_decision *d) {
    uint8_t payload[DT_PROTO_MAX_DATAGRAM];
    dt_proto_ack ack = {d->window, h->seq, DT_PROTO_ACK_APPLIED, 0};
    st->ns.decisions++;
    if (st->silent || st->core.stopped || !isfinite(d->omega_target) || d->omega_target < 0.0 ||
        d->omega_target > st->o.zeta + 1e-12 || !isfinite(d->proposed)) {
        ack.status = DT_PROTO_ACK_REFUSED;
        st->ns.refused++;
    } else if (d->valid_until_tick < (uint64_t)st->tick || d->window < (uint64_t)(st->tick / st->M)) {
        ack.status = DT_PROTO_ACK_EXPIRED;
        st->ns.expired++;
    } else if ((long long)d->window <= st->applied_window || (st->have_pending && st->pending.window == d->window)) {
        st->ns.duplicates++; /* a re-sent decision: acknowledge again */
    } else {
        st->pending = *d;
        st->have_pending = 1;
    }
    send_msg(st, DT_PROTO_ACK, payload, (uint32_t)dt_proto_put_ack(payload, &ack));
}

/* What the server sent since the last tick (bounded work per tick, whatever arrives: at most 8 tags computed and
 * 64 reads; what is refused before its tag is computed costs no tag). */
static void receive(station *st) {
    uint8_t rx[2048];
    int tags = 8, reads = 64;
    while (tags > 0 && reads-- > 0) {
        dt_proto_header h;
        const uint8_t *p;
        dt_proto_decision d;
        ssize_t n = recv(st->fd, rx, sizeof rx, MSG_DONTWAIT);
        int v;
        if (n < 0 && errno == ECONNREFUSED) continue; /* a pending ICMP error, reported once before the data */
        if (n < 0) break;
        v = dt_proto_open(rx, (size_t)n, st->down, st->session, 1u << DT_PROTO_DECISION, &st->replay, &h, &p);
        if (v != DT_PROTO_TRUNCATED && v != DT_PROTO_MALFORMED && v != DT_PROTO_UNEXPECTED) tags--;
        if (v != DT_PROTO_OK) {
            st->ns.dropped[v]++;
            continue;
        }
        st->last_heard = now_s();
        if (dt_proto_get_decision(p, h.payload_bytes, &d) != 0) {
            st->ns.dropped[DT_PROTO_MALFORMED]++;
            continue;
        }
        take_decision(st, &h, &d);
    }
    if (!st->silent && now_s() - st->last_heard > st->o.server_timeout) { /* expert only to the end */
        st->silent = 1;
        dt_rt_core_takeover(&st->core);
    }
}

/* A decision for this window applies once, at its start or as soon as it arrives (the core resets `decided` at
 * every window's end); without a server, --omega every window. */
static void decide(station *st) {
    dt_rt_core *c = &st->core;
    if (st->fd < 0 && c->sample_in_window == 0) dt_rt_core_decide(c, st->o.omega);
    if (st->have_pending && st->pending.window == (uint64_t)(st->tick / st->M) && !c->decided) {
        dt_rt_core_decide_target(c, st->pending.proposed, st->pending.omega_target);
        st->ns.applied++;
        st->lat_hist[c->sample_in_window < LAT_BINS ? c->sample_in_window : LAT_BINS]++;
        st->applied_window = (long long)st->pending.window;
        st->have_pending = 0;
    }
}

static void log_sample(station *st) {
    const dt_station_sample *s = &st->s;
    const dt_rt_out *out = &st->out;
    const double *r = s->has_desired ? s->desired : s->expert;
    fprintf(st->log, "%ld,%.9f,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.6f,%u\n", st->tick, s->t,
            s->expert[0], s->expert[1], s->expert[2], s->expert[0] + out->deviation[0],
            s->expert[1] + out->deviation[1], s->expert[2] + out->deviation[2], r[0], r[1], r[2], out->command[0],
            out->command[1], out->command[2], out->omega, out->flags);
}

/* The tick's telemetry sample (the trainee as read when the core accepted it, else as fused: X_E + the deviation
 * held), sent every `batch` samples. */
static void telemetry(station *st) {
    const dt_station_sample *s = &st->s;
    dt_proto_sample *ts = &st->tel.samples[st->tel.count];
    const double *r = s->has_desired ? s->desired : s->expert;
    int k, accepted = (st->out.flags & DT_RT_ACCEPTED) != 0;
    if (st->tel.count == 0) st->tel.first_tick = (uint64_t)st->tick;
    ts->t = s->t;
    for (k = 0; k < 3; k++) {
        ts->expert[k] = s->expert[k];
        ts->trainee[k] = accepted ? s->trainee[k] : s->expert[k] + st->out.deviation[k];
        ts->reference[k] = r[k];
    }
    ts->omega = st->out.omega;
    ts->flags = st->out.flags;
    ts->events = (uint32_t)st->out.expert_event | (uint32_t)st->out.trainee_event << 8;
    /* lockstep: the window's last samples go at its end, so that the server can decide the next one at once */
    if (++st->tel.count == (uint32_t)st->o.batch || (st->o.pace == PACE_LOCKSTEP && (st->tick + 1) % st->M == 0)) {
        double t0 = now_s();
        st->last_telemetry_bytes = (uint32_t)dt_proto_put_telemetry(st->last_telemetry, &st->tel);
        send_msg(st, DT_PROTO_TELEMETRY, st->last_telemetry, st->last_telemetry_bytes);
        st->spent_telemetry += now_s() - t0;
        st->tel.count = 0;
        if (st->o.pace == PACE_LOCKSTEP) { /* at most 10 000 datagrams a second: a server's receive buffer holds
                                             * about one window's telemetry, and a burst would overflow it */
            struct timespec gap = {0, 100000};
            nanosleep(&gap, NULL);
        }
    }
}

/* Lockstep: at a window's first sample, wait (polling the socket) until the server's decision for the window is
 * here, the server refused, or it was silent for --server-timeout (then the silent rule acts as in real time). */
static void await_decision(station *st) {
    long long window = (long long)(st->tick / st->M);
    double again = now_s();
    if (st->tick % st->M != 0 || window == 0) return;
    while (!st->silent && st->applied_window < window &&
           !(st->have_pending && st->pending.window == (uint64_t)window)) {
        struct pollfd p = {st->fd, POLLIN, 0};
        (void)poll(&p, 1, 2);
        receive(st);
        if (now_s() - again > 0.1) { /* not answered in 100 ms: the window's last telemetry again, whose last
                                      * sample closes the window at the server */
            if (st->last_telemetry_bytes)
                send_msg(st, DT_PROTO_TELEMETRY, st->last_telemetry, st->last_telemetry_bytes);
            again = now_s();
        }
    }
}

/* One period: the consoles, what the server said, the decision, the core's tick, the robot, the log, telemetry.
 * Returns 0 to go on, or 1 when the session ends (st->stop_reason says why). */
static int step(station *st) {
    int k, rc;
    dt_rt_in in;
    if ((rc = st->dev.read(&st->dev, &st->s)) <= 0) {
        if (rc < 0) fprintf(stderr, "dualtrain-station: the source failed: %s\n", st->dev.err);
        st->stop_reason = rc < 0 ? SOURCE_FAILED : ENDED;
        return 1;
    }
    if (st->bound && st->o.pace == PACE_LOCKSTEP) await_decision(st);
    if (st->bound) receive(st);
    decide(st);
    memset(&in, 0, sizeof in);
    in.t_expert = in.t_trainee = st->s.t;
    for (k = 0; k < 3; k++) {
        in.x_expert[k] = st->s.expert[k];
        in.x_trainee[k] = st->s.trainee[k];
        in.x_reference[k] = st->s.desired[k];
    }
    st->core.desired_reference = st->s.has_desired;
    dt_rt_tick(&st->core, &in, &st->out);
    if (st->out.flags & DT_RT_DECISION_TIMEOUT) st->timeouts++;
    st->filter_samples += (st->out.flags & DT_RT_FILTER) != 0;
    st->guard_samples += (st->out.flags & DT_RT_GUARD) != 0;
    if (st->sink.send_command(&st->sink, st->s.t, st->out.command, st->out.omega, st->out.flags) != 0)
        fprintf(stderr, "dualtrain-station: the sink failed: %s\n", st->sink.err);
    st->omega_sum += st->out.omega;
    if (st->applied_window >= 0 || st->o.omega >= 0.0) st->omega_sum_decided += st->out.omega, st->ticks_decided++;
    if (st->log) log_sample(st);
    if (st->bound) telemetry(st);
    dt_rt_core_idle(&st->core); /* the period's idle work: the filter's next re-projection, after the command went out */
    st->tick++;
    if (st->out.flags & DT_RT_WINDOW_END) {
        st->windows++;
        if (st->core.last_window_rmse > st->o.eps * (1.0 + 1e-9)) st->violations++;
        if (st->core.last_window_rmse > st->worst_rmse) st->worst_rmse = st->core.last_window_rmse;
        if (st->log) fflush(st->log); /* the log is on disk window by window */
    }
    if (st->out.flags & DT_RT_STOPPED) {
        st->stop_reason = EXPERT_FAULT;
        return 1;
    }
    return 0;
}

/* The loop: at each period's deadline (or at once, unpaced), one step; lateness is recorded either way. */
static void run(station *st) {
    struct timespec deadline;
    long period_ns = (long)floor(st->o.dt * 1e9 + 0.5);
    st->t_start = now_s();
    st->last_heard = st->t_start + st->o.window; /* the server has nothing to say before the first window closed */
    clock_gettime(CLOCK_MONOTONIC, &deadline);
    add_ns(&deadline, period_ns);
    for (;;) {
        double late = 0.0;
        if (st->o.pace == PACE_REALTIME) {
            wait_until(&deadline, (long)(st->o.spin_us * 1e3));
            late = late_us(&deadline);
            add_ns(&deadline, period_ns);
        }
        st->hist[late < 0 ? 0 : late >= HIST_BINS ? HIST_BINS : (int)late]++;
        if (late > st->worst_late) st->worst_late = late;
        if (late > 1e-3 * (double)period_ns) st->over_1ms++; /* later than one period */
        if (step(st)) break;
    }
    if (st->silent && st->stop_reason == ENDED) st->stop_reason = SILENT;
}

/* The session's end: the last telemetry, BYE (three times: one lost datagram would leave the server waiting out
 * its idle time-out; it ends the session on the first it opens), and every file closed. */
static void finish(station *st) {
    uint8_t payload[DT_PROTO_MAX_DATAGRAM];
    if (st->bound) {
        dt_proto_bye b = {(uint64_t)st->tick, (uint64_t)st->windows, st->tick ? st->omega_sum / (double)st->tick : 0.0,
                          (uint32_t)st->stop_reason, (uint32_t)st->violations};
        if (st->tel.count)
            send_msg(st, DT_PROTO_TELEMETRY, payload, (uint32_t)dt_proto_put_telemetry(payload, &st->tel));
        for (int k = 0; k < 3; k++) send_msg(st, DT_PROTO_BYE, payload, (uint32_t)dt_proto_put_bye(payload, &b));
    }
    if (st->fd >= 0) close(st->fd);
    if (st->log) fclose(st->log);
    if (st->sink.close) st->sink.close(&st->sink);
    st->dev.close(&st->dev);
    if (st->stop_reason == REFUSED)
        fprintf(stderr, "dualtrain-station: the server refused the session: %s\n", st->refusal);
}

static long quantile(const long *hist, int bins, long total, long per_100) {
    long acc = 0;
    int b;
    for (b = 0; b <= bins; b++) {
        acc += hist[b];
        if (total && acc * 100 >= total * per_100) return b;
    }
    return 0;
}

static void summary(const station *st) {
    long total = 0, lat_n = 0, lat_max = -1;
    int b;
    const net_stats *ns = &st->ns;
    for (b = 0; b <= HIST_BINS; b++) total += st->hist[b];
    for (b = 0; b <= LAT_BINS; b++) {
        lat_n += st->lat_hist[b];
        if (st->lat_hist[b]) lat_max = b;
    }
    printf("{\"decision_latency_p99_ms\": %.3f, \"decision_latency_max_ms\": %.3f, ",
           lat_n ? (double)quantile(st->lat_hist, LAT_BINS, lat_n, 99) * st->o.dt * 1e3 : 0.0,
           lat_max < 0 ? 0.0 : (double)lat_max * st->o.dt * 1e3);
    printf("\"ticks\": %ld, \"windows\": %ld, \"violations\": %ld, \"mean_omega\": %.6f, "
           "\"stop_reason\": \"%s\", \"pace\": \"%s\", \"period_late_p50_us\": %ld, \"period_late_p99_us\": %ld, "
           "\"period_late_max_us\": %.1f, \"periods_over_1ms\": %ld, \"decision_timeouts\": %ld, "
           "\"server_silent\": %d, \"session\": \"%016llx\", \"datagrams_sent\": %ld, \"send_errors\": %ld, "
           "\"decisions\": %ld, \"decisions_applied\": %ld, \"decisions_expired\": %ld, "
           "\"decisions_refused\": %ld, \"decisions_repeated\": %ld, \"dropped\": {\"truncated\": %ld, "
           "\"malformed\": %ld, \"unexpected\": %ld, \"forged\": %ld, \"wrong_session\": %ld, "
           "\"replayed\": %ld}, \"wall_s\": %.3f, \"telemetry_send_s\": %.4f, ",
           st->tick, st->windows, st->violations, st->tick ? st->omega_sum / (double)st->tick : 0.0,
           STOP_NAMES[st->stop_reason], PACE_NAMES[st->o.pace], quantile(st->hist, HIST_BINS, total, 50),
           quantile(st->hist, HIST_BINS, total, 99), st->worst_late, st->over_1ms, st->timeouts, st->silent,
           (unsigned long long)st->session, ns->sent, ns->send_errors, ns->decisions, ns->applied, ns->expired,
           ns->refused, ns->duplicates, ns->dropped[1], ns->dropped[2], ns->dropped[3], ns->dropped[4],
           ns->dropped[5], ns->dropped[6], now_s() - st->t_start, st->spent_telemetry);
    printf("\"settings\": {\"dt\": %.9g, \"window_samples\": %d, \"rmse_limit\": %.9g, \"max_authority\": %.9g, "
           "\"rate_limit\": %.9g, \"v_max\": %.9g, \"a_max\": %.9g, \"step_max\": %.9g, \"d_rate_max\": %.9g, "
           "\"d_band\": %.9g, \"bridge_samples\": %d, \"workspace\": [%.9g, %.9g, %.9g], \"decision_timeout\": %.9g, "
           "\"server_timeout\": %.9g, \"reproject_period\": %d}, \"filter_samples\": %ld, \"guard_samples\": %ld, "
           "\"worst_rmse_over_eps\": %.6f, \"mean_omega_decided\": %.6f, \"ticks_decided\": %ld, ",
           st->o.dt, st->M, st->o.eps, st->o.zeta, st->o.rate_limit, st->o.v_max, st->o.a_max, st->o.step_max,
           st->o.d_rate_max, st->o.d_band, (int)st->o.bridge_samples, st->o.workspace[0], st->o.workspace[1],
           st->o.workspace[2], st->o.decision_timeout, st->o.server_timeout, (int)st->o.reproject_period,
           st->filter_samples, st->guard_samples, st->o.eps > 0.0 ? st->worst_rmse / st->o.eps : 0.0,
           st->ticks_decided ? st->omega_sum_decided / (double)st->ticks_decided : 0.0, st->ticks_decided);
    printf("\"source\": {\"kind\": \"%s\", \"rate_hz\": %.9g, \"rows\": %ld, \"samples\": %ld, \"resampled\": %s}}\n",
           strncmp(st->o.source, "replay:", 7) ? "synthetic" : "replay", st->dev.rate_hz, st->dev.rows,
           st->dev.samples, fabs(st->dev.rate_hz * st->o.dt - 1.0) > 1e-6 ? "true" : "false");
}

int main(int argc, char **argv) {
    static station st; /* large (the histograms): not on the stack */
    int rc;
    if (!parse(argc, argv, &st.o)) return 2;
    if ((rc = open_io(&st)) != 0) return rc;
    if (st.o.rt) {
        struct sched_param sp = {80};
        if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) fprintf(stderr, "--rt: mlockall: %s (going on)\n", strerror(errno));
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "--rt: SCHED_FIFO: %s (going on)\n", strerror(errno));
    }
    configure(&st);
    st.applied_window = -1;
    if (st.fd >= 0 && !new_nonce(&st)) return fail("cannot read /dev/urandom for the session's nonce", NULL);
    if (st.fd >= 0) handshake(&st);
    if (st.stop_reason != REFUSED) run(&st);
    finish(&st);
    summary(&st);
    return st.stop_reason == SOURCE_FAILED || st.stop_reason == REFUSED ? 1 : 0;
}
