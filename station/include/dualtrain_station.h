/* dualtrain-station: the consoles and the robot as callbacks around the real-time core.
 *
 * A console source (both consoles of a station, and the desired trajectory when there is one) is a
 * dt_device: open it, read one sample per tick, close it.  The robot is a dt_sink: one command per
 * tick.  Two sources are built in (a recorded session in the project's CSV format, replayed, and a
 * synthetic stream) and two sinks (a CSV file and UDP datagrams); docs/station.md shows where a haptic
 * SDK (Force Dimension's dhdGetPosition, a ROS 2 subscription) and a robot driver (KUKA FRI's command
 * callback) plug in.  Reading and sending happen outside dt_rt_tick, which makes no system call.
 */
#ifndef DUALTRAIN_STATION_H
#define DUALTRAIN_STATION_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* One tick of the consoles: positions in metres, in the station's frame. */
typedef struct {
    double t;           /* the source's time stamp of the sample (s) */
    double expert[3];   /* X_E */
    double trainee[3];  /* X_T (NaN: the console had no usable sample) */
    double desired[3];  /* X_D, when has_desired */
    int has_desired;
} dt_station_sample;

typedef struct dt_device dt_device;
struct dt_device {
    void *ctx;
    /* Read the next tick's sample: 1 read, 0 the source has ended, < 0 an error (message in err). */
    int (*read)(dt_device *dev, dt_station_sample *out);
    void (*close)(dt_device *dev);
    double rate_hz; /* the source's own sample rate (a recording's: 1 / its median interval) */
    long rows;      /* a recording's data rows (0 for a stream) */
    long samples;   /* the samples it gives, at the station's period (-1: until it ends) */
    char err[1024];
};

typedef struct dt_sink dt_sink;
struct dt_sink {
    void *ctx;
    /* Send one command X_R (m) with the authority and the core's flags; 0 sent, < 0 an error. */
    int (*send_command)(dt_sink *sink, double t, const double command[3], double omega, unsigned flags);
    void (*close)(dt_sink *sink);
    char err[256];
};

/* A recorded session in the project's CSV format (optional "# units: m|cm|mm" line, header
 * t,expert_x..z,trainee_x..z[,desired_x..z], or planar without the z columns: z = 0), read and refused by the
 * rules and with the messages of the Python reader (load_session), resampled onto the period dt as
 * recording.resample does.  columns: NULL or the user's names for ours ("t=time,expert_x=ex"); units: NULL, or
 * "m", "cm" or "mm" for a file that declares none.  The whole file is checked before this returns: 0, or -1
 * with the reason in dev->err (the file, the line, the column). */
int dt_device_open_replay(dt_device *dev, const char *path, double dt, const char *columns, const char *units);
/* Check a column map ("ours=theirs,..."): 0, or -1 with recording.parse_column_map's message in err. */
int dt_replay_check_columns(const char *columns, char *err, size_t n);
/* A synthetic stream: the expert on a 5 cm figure-eight at 0.3 rad/s, the trainee offset by a smooth
 * deviation of rms `deviation` (m) and a 10 um sensor noise; `seconds` long; deterministic by `seed`. */
int dt_device_open_synthetic(dt_device *dev, double dt, double seconds, double deviation, unsigned seed);
/* A CSV file of commands (t, command_x..z, omega, flags), written as the session runs. */
int dt_sink_open_file(dt_sink *sink, const char *path);
/* UDP datagrams to host:port, one per tick: float64 t, command[3], omega, uint32 flags (44 bytes, LE). */
int dt_sink_open_udp(dt_sink *sink, const char *host_port);
/* No robot (the command is only logged). */
void dt_sink_open_none(dt_sink *sink);

#ifdef __cplusplus
}
#endif

#endif
