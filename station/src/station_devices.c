/* The station's built-in console sources and robot sinks (dualtrain_station.h). */
#define _POSIX_C_SOURCE 200809L
#include "dualtrain_station.h"

#include <errno.h>
#include <math.h>
#include <netdb.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define LINE_MAX_BYTES 4096

/* ---- replay of a recorded session (CSV) ------------------------------------------------------- */

typedef struct {
    FILE *f;
    char *buf;
    long line;
    int col[10]; /* t, expert xyz, trainee xyz, desired xyz (-1: absent) */
    int ncols;
    double scale; /* to metres */
    double last_t;
} replay_ctx;

static void replay_close(dt_device *dev) {
    replay_ctx *r = dev->ctx;
    if (!r) return;
    if (r->f) fclose(r->f);
    free(r->buf);
    free(r);
    dev->ctx = NULL;
}

static int replay_read(dt_device *dev, dt_station_sample *s) {
    replay_ctx *r = dev->ctx;
    double v[64];
    int n = 0, k;
    char *p, *end;
    for (;;) {
        if (!fgets(r->buf, LINE_MAX_BYTES, r->f)) return 0;
        r->line++;
        if (!strchr(r->buf, '\n') && !feof(r->f)) {
            snprintf(dev->err, sizeof dev->err, "line %ld is longer than %d bytes", r->line, LINE_MAX_BYTES);
            return -1;
        }
        if (r->buf[0] != '#' && strspn(r->buf, " \t\r\n") != strlen(r->buf)) break;
    }
    for (p = r->buf; n < 64;) {
        errno = 0;
        v[n] = strtod(p, &end);
        if (end == p || errno == ERANGE) {
            snprintf(dev->err, sizeof dev->err, "line %ld, column %d: not a number", r->line, n + 1);
            return -1;
        }
        n++;
        p = end + strspn(end, " \t");
        if (*p == ',') {
            p++;
            continue;
        }
        if (*p == '\r' || *p == '\n' || *p == '\0') break;
        snprintf(dev->err, sizeof dev->err, "line %ld, column %d: unexpected text", r->line, n);
        return -1;
    }
    if (n != r->ncols) {
        snprintf(dev->err, sizeof dev->err, "line %ld has %d columns, the header %d", r->line, n, r->ncols);
        return -1;
    }
    s->t = v[r->col[0]];
    if (!isfinite(s->t) || s->t <= r->last_t) {
        snprintf(dev->err, sizeof dev->err, "line %ld: time %g is not after the previous row's", r->line, s->t);
        return -1;
    }
    r->last_t = s->t;
    for (k = 0; k < 3; k++) {
        s->expert[k] = v[r->col[1 + k]] * r->scale;
        s->trainee[k] = v[r->col[4 + k]] * r->scale;
        s->desired[k] = r->col[7] >= 0 ? v[r->col[7 + k]] * r->scale : 0.0;
    }
    s->has_desired = r->col[7] >= 0;
    return 1;
}

int dt_device_open_replay(dt_device *dev, const char *path) {
    static const char *names[10] = {"t",         "expert_x",  "expert_y",  "expert_z",  "trainee_x",
                                    "trainee_y", "trainee_z", "desired_x", "desired_y", "desired_z"};
    replay_ctx *r = calloc(1, sizeof *r);
    char *tok, *save;
    int k, c;
    memset(dev, 0, sizeof *dev);
    if (!r || !(r->buf = malloc(LINE_MAX_BYTES))) {
        free(r);
        snprintf(dev->err, sizeof dev->err, "out of memory");
        return -1;
    }
    dev->ctx = r;
    dev->read = replay_read;
    dev->close = replay_close;
    r->scale = 1.0;
    r->last_t = -INFINITY;
    if (!(r->f = fopen(path, "r"))) {
        snprintf(dev->err, sizeof dev->err, "%s: %s", path, strerror(errno));
        replay_close(dev);
        return -1;
    }
    setvbuf(r->f, NULL, _IOFBF, 1 << 20); /* few reads of the file once the loop runs */
    for (;;) { /* comments (one may give the units), then the header */
        if (!fgets(r->buf, LINE_MAX_BYTES, r->f)) {
            snprintf(dev->err, sizeof dev->err, "%s: no header line", path);
            replay_close(dev);
            return -1;
        }
        r->line++;
        if (r->buf[0] != '#') break;
        {
            char unit[8] = "";
            if (sscanf(r->buf, "# units: %7s", unit) == 1) {
                if (!strcmp(unit, "m")) r->scale = 1.0;
                else if (!strcmp(unit, "cm")) r->scale = 0.01;
                else if (!strcmp(unit, "mm")) r->scale = 0.001;
                else {
                    snprintf(dev->err, sizeof dev->err, "%s, line %ld: units must be m, cm or mm, got %s", path,
                             r->line, unit);
                    replay_close(dev);
                    return -1;
                }
            }
        }
    }
    for (k = 0; k < 10; k++) r->col[k] = -1;
    for (c = 0, tok = strtok_r(r->buf, ",\r\n", &save); tok; tok = strtok_r(NULL, ",\r\n", &save), c++) {
        while (*tok == ' ') tok++;
        for (k = 0; k < 10; k++)
            if (!strcmp(tok, names[k])) r->col[k] = c;
    }
    r->ncols = c;
    for (k = 0; k < 7; k++)
        if (r->col[k] < 0) {
            snprintf(dev->err, sizeof dev->err, "%s: the header has no column %s", path, names[k]);
            replay_close(dev);
            return -1;
        }
    if ((r->col[7] < 0) != (r->col[8] < 0) || (r->col[7] < 0) != (r->col[9] < 0)) {
        snprintf(dev->err, sizeof dev->err, "%s: desired_x, desired_y, desired_z come together", path);
        replay_close(dev);
        return -1;
    }
    return 0;
}

/* ---- a synthetic stream ----------------------------------------------------------------------- */

typedef struct {
    double dt, deviation;
    long n, k;
    uint64_t rng;
} synth_ctx;

static double uniform01(uint64_t *s) { /* xorshift64*: deterministic, no libc state */
    *s ^= *s >> 12;
    *s ^= *s << 25;
    *s ^= *s >> 27;
    return (double)((*s * 2685821657736338717ull) >> 11) * (1.0 / 9007199254740992.0);
}

static double normal01(uint64_t *s) {
    double u = uniform01(s), v = uniform01(s);
    return sqrt(-2.0 * log(u > 1e-300 ? u : 1e-300)) * cos(6.283185307179586 * v);
}

static int synth_read(dt_device *dev, dt_station_sample *s) {
    synth_ctx *g = dev->ctx;
    double t, a;
    int k;
    if (g->k >= g->n) return 0;
    t = (double)g->k * g->dt;
    a = 0.3 * t;
    s->t = t;
    s->expert[0] = 0.05 * sin(a); /* a 5 cm figure-eight */
    s->expert[1] = 0.05 * sin(a) * cos(a);
    s->expert[2] = 0.01 * sin(0.5 * a);
    /* a smooth deviation of rms `deviation`: two slow sines per axis in the plane */
    s->trainee[0] = s->expert[0] + g->deviation * (sin(0.9 * t) + 0.5 * sin(2.3 * t + 1.0)) / 0.79;
    s->trainee[1] = s->expert[1] + g->deviation * (cos(0.7 * t) + 0.5 * sin(1.9 * t)) / 0.79;
    s->trainee[2] = s->expert[2];
    for (k = 0; k < 3; k++) {
        s->expert[k] += 1e-5 * normal01(&g->rng);
        s->trainee[k] += 1e-5 * normal01(&g->rng);
        s->desired[k] = 0.0;
    }
    s->has_desired = 0;
    g->k++;
    return 1;
}

static void synth_close(dt_device *dev) {
    free(dev->ctx);
    dev->ctx = NULL;
}

int dt_device_open_synthetic(dt_device *dev, double dt, double seconds, double deviation, unsigned seed) {
    synth_ctx *g = calloc(1, sizeof *g);
    memset(dev, 0, sizeof *dev);
    if (!g) {
        snprintf(dev->err, sizeof dev->err, "out of memory");
        return -1;
    }
    g->dt = dt;
    g->n = (long)floor(seconds / dt + 0.5);
    g->deviation = deviation;
    g->rng = 0x9e3779b97f4a7c15ull ^ (uint64_t)seed;
    dev->ctx = g;
    dev->read = synth_read;
    dev->close = synth_close;
    return 0;
}

/* ---- robot sinks ------------------------------------------------------------------------------ */

static int file_send(dt_sink *sink, double t, const double x[3], double omega, unsigned flags) {
    if (fprintf((FILE *)sink->ctx, "%.9f,%.9g,%.9g,%.9g,%.6f,%u\n", t, x[0], x[1], x[2], omega, flags) < 0) {
        snprintf(sink->err, sizeof sink->err, "write failed: %s", strerror(errno));
        return -1;
    }
    return 0;
}

static void file_close(dt_sink *sink) {
    if (sink->ctx) fclose((FILE *)sink->ctx);
    sink->ctx = NULL;
}

int dt_sink_open_file(dt_sink *sink, const char *path) {
    FILE *f;
    memset(sink, 0, sizeof *sink);
    if (!(f = fopen(path, "wx"))) { /* never replaces a file */
        snprintf(sink->err, sizeof sink->err, "%s: %s", path, errno == EEXIST ? "exists" : strerror(errno));
        return -1;
    }
    fprintf(f, "t,command_x,command_y,command_z,omega,flags\n");
    sink->ctx = f;
    sink->send_command = file_send;
    sink->close = file_close;
    return 0;
}

typedef struct {
    int fd;
    struct sockaddr_storage to;
    socklen_t to_len;
} udp_ctx;

static int udp_send(dt_sink *sink, double t, const double x[3], double omega, unsigned flags) {
    udp_ctx *u = sink->ctx;
    unsigned char b[44];
    double v[5] = {t, x[0], x[1], x[2], omega};
    int i, j;
    for (i = 0; i < 5; i++) { /* little-endian float64s, then the flags */
        uint64_t w;
        memcpy(&w, &v[i], 8);
        for (j = 0; j < 8; j++) b[8 * i + j] = (unsigned char)(w >> (8 * j));
    }
    for (j = 0; j < 4; j++) b[40 + j] = (unsigned char)(flags >> (8 * j));
    if (sendto(u->fd, b, sizeof b, MSG_DONTWAIT, (struct sockaddr *)&u->to, u->to_len) < 0 && errno != EAGAIN) {
        snprintf(sink->err, sizeof sink->err, "send failed: %s", strerror(errno));
        return -1;
    }
    return 0;
}

static void udp_close(dt_sink *sink) {
    udp_ctx *u = sink->ctx;
    if (u) {
        close(u->fd);
        free(u);
    }
    sink->ctx = NULL;
}

int dt_sink_open_udp(dt_sink *sink, const char *host_port) {
    char host[256];
    const char *colon = strrchr(host_port, ':');
    struct addrinfo hints, *res = NULL;
    udp_ctx *u;
    int rc;
    memset(sink, 0, sizeof *sink);
    if (!colon || colon == host_port || (size_t)(colon - host_port) >= sizeof host) {
        snprintf(sink->err, sizeof sink->err, "expected HOST:PORT, got %s", host_port);
        return -1;
    }
    memcpy(host, host_port, (size_t)(colon - host_port));
    host[colon - host_port] = '\0';
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_DGRAM;
    if ((rc = getaddrinfo(host, colon + 1, &hints, &res)) != 0) {
        snprintf(sink->err, sizeof sink->err, "%s: %s", host_port, gai_strerror(rc));
        return -1;
    }
    u = calloc(1, sizeof *u);
    if (!u || (u->fd = socket(res->ai_family, SOCK_DGRAM, 0)) < 0) {
        snprintf(sink->err, sizeof sink->err, "socket: %s", strerror(errno));
        free(u);
        freeaddrinfo(res);
        return -1;
    }
    memcpy(&u->to, res->ai_addr, res->ai_addrlen);
    u->to_len = (socklen_t)res->ai_addrlen;
    freeaddrinfo(res);
    sink->ctx = u;
    sink->send_command = udp_send;
    sink->close = udp_close;
    return 0;
}

static int none_send(dt_sink *sink, double t, const double x[3], double omega, unsigned flags) {
    (void)sink, (void)t, (void)x, (void)omega, (void)flags;
    return 0;
}

void dt_sink_open_none(dt_sink *sink) {
    memset(sink, 0, sizeof *sink);
    sink->send_command = none_send;
}
