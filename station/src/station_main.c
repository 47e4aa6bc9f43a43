/* dualtrain-station: the 1 kHz loop of a dual-user training station, on the real-time core.
 *
 * Every period: wait for the deadline (clock_nanosleep to a margin before it, then spin), read both
 * consoles from the source, run dt_rt_tick (screening, authority, budget guard, fusion), send the
 * command to the robot sink, log the sample.  Every `batch` samples a TELEMETRY datagram goes to the
 * server; DECISION datagrams from it are opened (authenticated, fresh, for this session) and applied at
 * their window, each acknowledged.  No decision in time -> the core's timeout: expert only for the rest of
 * the window; the server silent for longer than --server-timeout -> expert only to the end.  Prints a
 * JSON summary on stdout.  Run with --help for the options.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <sched.h>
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

static const char *USAGE =
    "usage: dualtrain-station [options]\n"
    "  --source synthetic | replay:FILE.csv   the consoles (default synthetic)\n"
    "  --seconds S          length of the synthetic stream (default 10)\n"
    "  --deviation M        synthetic trainee's rms deviation in m (default 0.002)\n"
    "  --seed N             synthetic stream's seed (default 0)\n"
    "  --dt S               sample period in s (default 0.001)\n"
    "  --window S           decision window in s (default 1)\n"
    "  --eps M              RMSE limit epsilon in m (default 0.002)\n"
    "  --zeta Z             largest authority (default 1)\n"
    "  --omega W            no server: the same decision (target zeta*W) every window\n"
    "  --server HOST:PORT   the window-rate server (protocol v2); needs --key\n"
    "  --key FILE           the session key file (64 hex digits, mode 0600)\n"
    "  --batch N            samples per telemetry datagram, 1..10 (default 10)\n"
    "  --decision-timeout S no decision this long into a window -> expert only (default 0.1)\n"
    "  --server-timeout S   no authentic datagram from the server this long -> expert only to the end (default 5)\n"
    "  --sink none | file:PATH | udp:HOST:PORT   the robot's commands (default none)\n"
    "  --log FILE           per-sample log (CSV), written as the session runs; never replaced\n"
    "  --rt                 SCHED_FIFO and mlockall; reported and skipped when not permitted\n"
    "  --spin-us US         sleep to this long before each deadline, then spin (default 400)\n";

typedef struct {
    const char *source, *server, *key_file, *sink, *log;
    double seconds, deviation, dt, window, eps, zeta, omega, decision_timeout, server_timeout, spin_us;
    unsigned seed;
    int batch, rt;
} options;

static int fail(const char *what, const char *detail) {
    fprintf(stderr, "dualtrain-station: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    return 2;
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

static int parse(int argc, char **argv, options *o) {
    int i;
    double v;
    *o = (options){"synthetic", NULL, NULL, "none", NULL, 10.0, 0.002, 1e-3, 1.0, 0.002, 1.0, -1.0, 0.1, 5.0, 400.0,
                   0, 10, 0};
    for (i = 1; i < argc; i++) {
        const char *a = argv[i], *val = i + 1 < argc ? argv[i + 1] : NULL;
        int ok = 1;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            fputs(USAGE, stdout);
            exit(0);
        } else if (!strcmp(a, "--rt")) {
            o->rt = 1;
            continue;
        }
        if (!val) return fail("missing value after", a), 0;
        i++;
        if (!strcmp(a, "--source")) o->source = val;
        else if (!strcmp(a, "--server")) o->server = val;
        else if (!strcmp(a, "--key")) o->key_file = val;
        else if (!strcmp(a, "--sink")) o->sink = val;
        else if (!strcmp(a, "--log")) o->log = val;
        else if (!strcmp(a, "--seconds")) ok = number(a, val, 1e-3, 864000.0, &o->seconds);
        else if (!strcmp(a, "--deviation")) ok = number(a, val, 0.0, 0.1, &o->deviation);
        else if (!strcmp(a, "--dt")) ok = number(a, val, 1e-4, 0.1, &o->dt);
        else if (!strcmp(a, "--window")) ok = number(a, val, 1e-2, 100.0, &o->window);
        else if (!strcmp(a, "--eps")) ok = number(a, val, 1e-6, 1.0, &o->eps);
        else if (!strcmp(a, "--zeta")) ok = number(a, val, 0.0, 1.0, &o->zeta);
        else if (!strcmp(a, "--omega")) ok = number(a, val, 0.0, 1.0, &o->omega);
        else if (!strcmp(a, "--decision-timeout")) ok = number(a, val, 0.0, 100.0, &o->decision_timeout);
        else if (!strcmp(a, "--server-timeout")) ok = number(a, val, 0.01, 3600.0, &o->server_timeout);
        else if (!strcmp(a, "--spin-us")) ok = number(a, val, 0.0, 100000.0, &o->spin_us);
        else if (!strcmp(a, "--seed") && (ok = number(a, val, 0, 4294967295.0, &v))) o->seed = (unsigned)v;
        else if (!strcmp(a, "--batch") && (ok = number(a, val, 1, DT_PROTO_MAX_BATCH, &v))) o->batch = (int)v;
        else if (ok) return fail("unknown option", a), 0;
        if (!ok) return 0;
    }
    if (o->server && !o->key_file) return fail("--server needs --key FILE", NULL), 0;
    if (!o->server && o->omega < 0.0) return fail("give --server HOST:PORT (with --key) or --omega W", NULL), 0;
    return 1;
}

static int read_key(const char *path, uint8_t key[32]) {
    struct stat st;
    char text[80];
    FILE *f;
    size_t n, k;
    if (stat(path, &st) != 0) return fail("cannot read the key file", strerror(errno)), 0;
    if (st.st_mode & 077) return fail("the key file is accessible to group or others; chmod 600 it", path), 0;
    if (!(f = fopen(path, "r"))) return fail("cannot open the key file", strerror(errno)), 0;
    n = fread(text, 1, sizeof text - 1, f);
    fclose(f);
    text[n] = '\0';
    while (n > 0 && (text[n - 1] == '\n' || text[n - 1] == '\r' || text[n - 1] == ' ')) text[--n] = '\0';
    if (n != 64) return fail("the key file must hold 64 hex digits", path), 0;
    for (k = 0; k < 32; k++) {
        unsigned v;
        if (sscanf(text + 2 * k, "%2x", &v) != 1) return fail("the key file must hold 64 hex digits", path), 0;
        key[k] = (uint8_t)v;
    }
    return 1;
}

static int connect_udp(const char *host_port) {
    char host[256];
    const char *colon = strrchr(host_port, ':');
    struct addrinfo hints, *res = NULL;
    int fd, rc;
    if (!colon || colon == host_port || (size_t)(colon - host_port) >= sizeof host) return -1;
    memcpy(host, host_port, (size_t)(colon - host_port));
    host[colon - host_port] = '\0';
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    if ((rc = getaddrinfo(host, colon + 1, &hints, &res)) != 0) return -1;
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

typedef struct {
    long sent, send_errors, decisions, applied, expired, refused, duplicates;
    long dropped[DT_PROTO_REASONS];
    uint64_t seq;
} net_stats;

static void send_msg(int fd, int kind, uint64_t session, net_stats *ns, const uint8_t *payload, uint32_t n,
                     const uint8_t key[32]) {
    uint8_t dg[DT_PROTO_MAX_DATAGRAM];
    size_t len = dt_proto_seal(dg, sizeof dg, kind, session, ++ns->seq, payload, n, key);
    if (len && send(fd, dg, len, MSG_DONTWAIT) == (ssize_t)len) ns->sent++;
    else ns->send_errors++;
}

int main(int argc, char **argv) {
    options o;
    dt_device dev;
    dt_sink sink;
    dt_rt_core core;
    dt_rt_in in;
    dt_rt_out out;
    dt_station_sample s;
    net_stats ns;
    dt_proto_replay replay;
    dt_proto_telemetry tel;
    uint8_t key[32], payload[DT_PROTO_MAX_DATAGRAM], rx[2048];
    static long hist[HIST_BINS + 1], lat_hist[LAT_BINS + 1];
    FILE *log = NULL;
    int fd = -1, rc, stop_reason = 0, silent = 0, have_pending = 0, M;
    long tick = 0, windows = 0, violations = 0, over_1ms = 0, timeouts = 0;
    long long applied_window = -1;
    double omega_sum = 0.0, worst_late = 0.0, last_heard, t_start, spent_telemetry = 0.0;
    uint64_t session = 0;
    dt_proto_decision pending = {0, 0.0, 0.0, 0.0, 0, 0, 0};
    struct timespec deadline;

    if (!parse(argc, argv, &o)) return 2;
    memset(&ns, 0, sizeof ns);
    memset(&replay, 0, sizeof replay);
    M = (int)floor(o.window / o.dt + 0.5);
    if (!strncmp(o.source, "replay:", 7)) rc = dt_device_open_replay(&dev, o.source + 7);
    else if (!strcmp(o.source, "synthetic")) rc = dt_device_open_synthetic(&dev, o.dt, o.seconds, o.deviation, o.seed);
    else return fail("--source must be synthetic or replay:FILE.csv, got", o.source);
    if (rc) return fail("cannot open the source", dev.err);
    if (!strcmp(o.sink, "none")) dt_sink_open_none(&sink), rc = 0;
    else if (!strncmp(o.sink, "file:", 5)) rc = dt_sink_open_file(&sink, o.sink + 5);
    else if (!strncmp(o.sink, "udp:", 4)) rc = dt_sink_open_udp(&sink, o.sink + 4);
    else return fail("--sink must be none, file:PATH or udp:HOST:PORT, got", o.sink);
    if (rc) return fail("cannot open the sink", sink.err);
    if (o.log) {
        int lfd = open(o.log, O_WRONLY | O_CREAT | O_EXCL, 0644); /* never replaces a log */
        if (lfd < 0 || !(log = fdopen(lfd, "w"))) return fail("cannot create the log (it may exist)", o.log);
        setvbuf(log, NULL, _IOFBF, 1 << 20);
        fprintf(log, "tick,t,expert_x,expert_y,expert_z,trainee_x,trainee_y,trainee_z,reference_x,reference_y,"
                     "reference_z,command_x,command_y,command_z,omega,flags\n");
    }
    if (o.server) {
        int ur = open("/dev/urandom", O_RDONLY);
        if (!read_key(o.key_file, key)) return 2;
        if ((fd = connect_udp(o.server)) < 0) return fail("cannot reach the server address", o.server);
        if (ur < 0 || read(ur, &session, sizeof session) != (ssize_t)sizeof session) session = (uint64_t)time(NULL);
        if (ur >= 0) close(ur);
    }
    if (o.rt) {
        struct sched_param sp = {80};
        if (mlockall(MCL_CURRENT | MCL_FUTURE) != 0) fprintf(stderr, "--rt: mlockall: %s (going on)\n", strerror(errno));
        if (sched_setscheduler(0, SCHED_FIFO, &sp) != 0)
            fprintf(stderr, "--rt: SCHED_FIFO: %s (going on)\n", strerror(errno));
    }

    dt_rt_core_defaults(&core);
    core.dt = o.dt;
    core.watch.dt = o.dt;
    core.window_samples = M;
    core.rmse_limit = o.eps;
    core.authority.max_authority = o.zeta;
    core.decision_timeout = o.decision_timeout;
    dt_rt_core_reset(&core, 0.0);
    memset(&in, 0, sizeof in);
    memset(&tel, 0, sizeof tel);
    dt_proto_hello hello = {o.dt, (uint32_t)M, 0, o.eps, o.zeta, core.authority.rate_limit, (uint32_t)o.batch, 0};
    if (fd >= 0) send_msg(fd, DT_PROTO_HELLO, session, &ns, payload, (uint32_t)dt_proto_put_hello(payload, &hello), key);
    t_start = now_s();
    last_heard = t_start + o.window; /* the server has nothing to say before the first window has closed */
    clock_gettime(CLOCK_MONOTONIC, &deadline);
    add_ns(&deadline, 1000000L);

    for (;;) {
        double late;
        int k;
        wait_until(&deadline, (long)(o.spin_us * 1e3));
        late = late_us(&deadline);
        hist[late < 0 ? 0 : late >= HIST_BINS ? HIST_BINS : (int)late]++;
        if (late > worst_late) worst_late = late;
        if (late > 1000.0) over_1ms++;
        add_ns(&deadline, (long)floor(o.dt * 1e9 + 0.5));

        if ((rc = dev.read(&dev, &s)) <= 0) {
            if (rc < 0) fprintf(stderr, "dualtrain-station: the source failed: %s\n", dev.err);
            stop_reason = rc < 0 ? 2 : 0;
            break;
        }
        /* decisions: apply at the window they are for, acknowledge each */
        if (fd >= 0) {
            ssize_t n;
            int budget = 8; /* bounded work per tick, whatever arrives */
            while (budget-- > 0 && (n = recv(fd, rx, sizeof rx, MSG_DONTWAIT)) > 0) {
                dt_proto_header h;
                const uint8_t *p;
                dt_proto_decision d;
                dt_proto_ack ack = {0, 0, DT_PROTO_ACK_APPLIED, 0};
                int v = dt_proto_open(rx, (size_t)n, key, session, 1u << DT_PROTO_DECISION, &replay, &h, &p);
                if (v != DT_PROTO_OK) {
                    ns.dropped[v]++;
                    continue;
                }
                last_heard = now_s();
                if (dt_proto_get_decision(p, h.payload_bytes, &d) != 0) {
                    ns.dropped[DT_PROTO_MALFORMED]++;
                    continue;
                }
                ns.decisions++;
                ack.window = d.window;
                ack.decision_seq = h.seq;
                if (silent || core.stopped || !isfinite(d.omega_target) || d.omega_target < 0.0 ||
                    d.omega_target > o.zeta + 1e-12) {
                    ack.status = DT_PROTO_ACK_REFUSED;
                    ns.refused++;
                } else if (d.valid_until_tick < (uint64_t)tick || d.window < (uint64_t)(tick / M)) {
                    ack.status = DT_PROTO_ACK_EXPIRED;
                    ns.expired++;
                } else if ((long long)d.window <= applied_window || (have_pending && pending.window == d.window)) {
                    ns.duplicates++; /* a re-sent decision: acknowledge again */
                } else {
                    pending = d;
                    have_pending = 1;
                }
                send_msg(fd, DT_PROTO_ACK, session, &ns, payload, (uint32_t)dt_proto_put_ack(payload, &ack), key);
            }
            if (!ns.decisions && tick % 200 == 199) /* until the server answers, HELLO again every 200 ticks */
                send_msg(fd, DT_PROTO_HELLO, session, &ns, payload, (uint32_t)dt_proto_put_hello(payload, &hello),
                         key);
            if (!silent && now_s() - last_heard > o.server_timeout) { /* expert only to the end */
                silent = 1;
                dt_rt_core_takeover(&core);
            }
        }
        if (fd < 0 && core.sample_in_window == 0) dt_rt_core_decide(&core, o.omega); /* no server: --omega */
        /* a decision for this window applies once, at its start or as soon as it arrives (the core resets
         * `decided` at every window's end) */
        if (have_pending && pending.window == (uint64_t)(tick / M) && !core.decided) {
            dt_rt_core_decide(&core, o.zeta > 0.0 ? pending.omega_target / o.zeta : 0.0);
            ns.applied++;
            lat_hist[core.sample_in_window < LAT_BINS ? core.sample_in_window : LAT_BINS]++;
            applied_window = (long long)pending.window;
            have_pending = 0;
        }
        in.t_expert = in.t_trainee = s.t;
        for (k = 0; k < 3; k++) {
            in.x_expert[k] = s.expert[k];
            in.x_trainee[k] = s.trainee[k];
            in.x_reference[k] = s.desired[k];
        }
        core.desired_reference = s.has_desired;
        dt_rt_tick(&core, &in, &out);
        if (out.flags & DT_RT_DECISION_TIMEOUT) timeouts++;
        if (sink.send_command(&sink, s.t, out.command, out.omega, out.flags) != 0)
            fprintf(stderr, "dualtrain-station: the sink failed: %s\n", sink.err);
        omega_sum += out.omega;
        if (log) {
            const double *r = s.has_desired ? s.desired : s.expert;
            fprintf(log, "%ld,%.9f,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.9g,%.6f,%u\n", tick, s.t,
                    s.expert[0], s.expert[1], s.expert[2], s.expert[0] + out.deviation[0],
                    s.expert[1] + out.deviation[1], s.expert[2] + out.deviation[2], r[0], r[1], r[2],
                    out.command[0], out.command[1], out.command[2], out.omega, out.flags);
        }
        if (fd >= 0) { /* telemetry */
            dt_proto_sample *ts = &tel.samples[tel.count];
            const double *r = s.has_desired ? s.desired : s.expert;
            if (tel.count == 0) tel.first_tick = (uint64_t)tick;
            ts->t = s.t;
            for (k = 0; k < 3; k++) {
                ts->expert[k] = s.expert[k];
                ts->trainee[k] = s.expert[k] + out.deviation[k];
                ts->reference[k] = r[k];
            }
            ts->omega = out.omega;
            ts->flags = out.flags;
            ts->events = (uint32_t)out.expert_event | (uint32_t)out.trainee_event << 8;
            if (++tel.count == (uint32_t)o.batch) {
                double t0 = now_s();
                send_msg(fd, DT_PROTO_TELEMETRY, session, &ns, payload,
                         (uint32_t)dt_proto_put_telemetry(payload, &tel), key);
                spent_telemetry += now_s() - t0;
                tel.count = 0;
            }
        }
        tick++;
        if (out.flags & DT_RT_WINDOW_END) {
            windows++;
            if (core.last_window_rmse > o.eps * (1.0 + 1e-9)) violations++;
            if (log) fflush(log); /* the log is on disk window by window */
        }
        if (out.flags & DT_RT_STOPPED) {
            stop_reason = 3;
            break;
        }
    }
    if (silent && stop_reason == 0) stop_reason = 1;
    if (fd >= 0) {
        dt_proto_bye b = {(uint64_t)tick, (uint64_t)windows, tick ? omega_sum / (double)tick : 0.0,
                          (uint32_t)stop_reason, (uint32_t)violations};
        if (tel.count) send_msg(fd, DT_PROTO_TELEMETRY, session, &ns, payload,
                                (uint32_t)dt_proto_put_telemetry(payload, &tel), key);
        /* BYE three times (each its own sequence number): one datagram lost on a lossy link would leave the
           server waiting out its idle time-out; it ends the session on the first it opens */
        for (int k = 0; k < 3; k++)
            send_msg(fd, DT_PROTO_BYE, session, &ns, payload, (uint32_t)dt_proto_put_bye(payload, &b), key);
        close(fd);
    }
    if (log) fclose(log);
    if (sink.close) sink.close(&sink);
    dev.close(&dev);
    {
        long total = 0, acc = 0, p50 = -1, p99 = -1;
        int b;
        for (b = 0; b <= HIST_BINS; b++) total += hist[b];
        for (b = 0; b <= HIST_BINS; b++) {
            acc += hist[b];
            if (p50 < 0 && acc * 2 >= total) p50 = b;
            if (p99 < 0 && acc * 100 >= total * 99) p99 = b;
        }
        long lat_n = 0, lat_acc = 0, lat_p99 = -1, lat_max = -1;
        for (b = 0; b <= LAT_BINS; b++) lat_n += lat_hist[b];
        for (b = 0; b <= LAT_BINS; b++) {
            lat_acc += lat_hist[b];
            if (lat_hist[b]) lat_max = b;
            if (lat_p99 < 0 && lat_n && lat_acc * 100 >= lat_n * 99) lat_p99 = b;
        }
        printf("{\"decision_latency_p99_ms\": %.3f, \"decision_latency_max_ms\": %.3f, ",
               lat_p99 < 0 ? 0.0 : (double)lat_p99 * o.dt * 1e3, lat_max < 0 ? 0.0 : (double)lat_max * o.dt * 1e3);
        printf("\"ticks\": %ld, \"windows\": %ld, \"violations\": %ld, \"mean_omega\": %.6f, "
               "\"stop_reason\": \"%s\", \"period_late_p50_us\": %ld, \"period_late_p99_us\": %ld, "
               "\"period_late_max_us\": %.1f, \"periods_over_1ms\": %ld, \"decision_timeouts\": %ld, "
               "\"server_silent\": %d, \"session\": \"%016llx\", \"datagrams_sent\": %ld, \"send_errors\": %ld, "
               "\"decisions\": %ld, \"decisions_applied\": %ld, \"decisions_expired\": %ld, "
               "\"decisions_refused\": %ld, \"decisions_repeated\": %ld, \"dropped\": {\"truncated\": %ld, "
               "\"malformed\": %ld, \"unexpected\": %ld, \"forged\": %ld, \"wrong_session\": %ld, "
               "\"replayed\": %ld}, \"wall_s\": %.3f, \"telemetry_send_s\": %.4f}\n",
               tick, windows, violations, tick ? omega_sum / (double)tick : 0.0,
               (const char *[]){"consoles ended", "server silent", "source failed", "expert fault"}[stop_reason],
               p50 < 0 ? 0 : p50, p99 < 0 ? 0 : p99, worst_late, over_1ms, timeouts, silent,
               (unsigned long long)session, ns.sent, ns.send_errors, ns.decisions, ns.applied, ns.expired,
               ns.refused, ns.duplicates, ns.dropped[1], ns.dropped[2], ns.dropped[3], ns.dropped[4],
               ns.dropped[5], ns.dropped[6], now_s() - t_start, spent_telemetry);
    }
    return stop_reason == 2 ? 1 : 0;
}
