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
    dev->rate_hz = 1.0 / dt;
    dev->samples = g->n;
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
