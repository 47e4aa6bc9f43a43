/* A minimal station for `dualtrain serve`, in C: both consoles' samples at 1 kHz, one command back per sample.
 *
 * The packets are the fixed little-endian structs of docs/server.md.  This client plays both consoles on
 * a synthetic circle (the trainee a little off the expert), prints the round-trip times and the flags.
 *
 *   cc -O2 -o dualtrain_client dualtrain_client.c -lm
 *   dualtrain serve --port 47000 &           # in another terminal
 *   ./dualtrain_client 127.0.0.1 47000 2000  # host, port, ticks
 */
#define _POSIX_C_SOURCE 200809L
#include <arpa/inet.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#pragma pack(push, 1)
typedef struct { char magic[2]; uint8_t version, kind, console, status; uint16_t reserved; uint32_t seq;
                 uint32_t pad; double timestamp; double pos[3]; } dt_sample;            /* 48 bytes */
typedef struct { char magic[2]; uint8_t version, kind, console, flags; uint16_t reserved; uint32_t seq;
                 uint32_t window; double timestamp; double cmd[3]; double omega, phi, server_time; } dt_command;
#pragma pack(pop)                                                                     /* 72 bytes */

enum { EXPERT = 0, TRAINEE = 1, FLAG_TRAINEE_FALLBACK = 1, FLAG_EXPERT_HOLD = 2, FLAG_STOPPED = 4 };

static double now_s(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return ts.tv_sec + 1e-9 * ts.tv_nsec;
}

static void send_sample(int fd, const struct sockaddr_in *to, uint8_t console, uint32_t seq, double t,
                        const double p[3]) {
  dt_sample s = {{'D', 'T'}, 1, 1, console, 0, 0, seq, 0, t, {p[0], p[1], p[2]}};
  sendto(fd, &s, sizeof s, 0, (const struct sockaddr *)to, sizeof *to);
}

static int cmp(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

int main(int argc, char **argv) {
  if (argc < 4) { fprintf(stderr, "usage: %s HOST PORT TICKS\n", argv[0]); return 2; }
  int ticks = atoi(argv[3]);
  if (ticks < 1) { fprintf(stderr, "TICKS must be >= 1\n"); return 2; }
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  struct sockaddr_in srv = {0};
  srv.sin_family = AF_INET;
  srv.sin_port = htons((uint16_t)atoi(argv[2]));
  if (inet_pton(AF_INET, argv[1], &srv.sin_addr) != 1) { fprintf(stderr, "bad host %s\n", argv[1]); return 2; }
  struct timeval tv = {0, 1000}; /* poll the socket every 1 ms at most */
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  double *rtt = malloc(sizeof(double) * 2 * (size_t)ticks);
  int n_rtt = 0, missed = 0, late = 0, fallbacks = 0, holds = 0, stopped = 0;
  double t0 = now_s();
  for (int k = 0; k < ticks; k++) {
    double t = 1e-3 * k, due = t0 + t;
    while (now_s() < due) { }  /* a haptic loop's 1 kHz clock */
    double xe[3] = {0.03 * cos(t), 0.03 * sin(t), 0.0};
    double xt[3] = {xe[0] + 0.001 * sin(3 * t), xe[1], xe[2] + 0.0005};
    double sent = now_s();
    send_sample(fd, &srv, EXPERT, (uint32_t)k, t, xe);
    send_sample(fd, &srv, TRAINEE, (uint32_t)k, t, xt);
    int on_time = 0;
    while (on_time < 2 && now_s() < sent + 5e-3) {  /* both commands of tick k, within 5 ms */
      dt_command c;
      ssize_t m = recv(fd, &c, sizeof c, 0);
      if (m != (ssize_t)sizeof c || c.magic[0] != 'D' || c.kind != 2) continue;
      if (c.seq != (uint32_t)k) { late++; continue; }  /* an earlier tick's command, arriving late */
      on_time++;
      rtt[n_rtt++] = 1e3 * (now_s() - sent);
      fallbacks += (c.flags & FLAG_TRAINEE_FALLBACK) != 0;
      holds += (c.flags & FLAG_EXPERT_HOLD) != 0;
      stopped += (c.flags & FLAG_STOPPED) != 0;
      if (k == ticks - 1 && on_time == 1)
        printf("last command (%.5f, %.5f, %.5f) m, omega %.3f, phi %.3f\n", c.cmd[0], c.cmd[1], c.cmd[2],
               c.omega, c.phi);
    }
    missed += 2 - on_time;
  }
  int lost = missed - late; /* never arrived at all */
  qsort(rtt, (size_t)n_rtt, sizeof(double), cmp);
  if (n_rtt)
    printf("%d commands on time, %d late, %d lost; round trip p50 %.3f ms, p99 %.3f ms, max %.3f ms\n", n_rtt,
           late, lost, rtt[n_rtt / 2], rtt[(int)(0.99 * (n_rtt - 1))], rtt[n_rtt - 1]);
  printf("flags: %d trainee fallbacks, %d expert holds, %d stopped\n", fallbacks, holds, stopped);
  free(rtt);
  close(fd);
  return lost ? 1 : 0;
}
