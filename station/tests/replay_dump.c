/* Test helper: open a recording as the station's replay does and print what it reads, one grid sample per line
 * (t, expert xyz, trainee xyz, desired xyz, %.17g), or the refusal on stderr with exit 2.
 * usage: replay_dump FILE DT [COLUMNS|-] [UNITS|-] [rewrite]   (tests/test_station_replay.py compares it with
 * Python's); "rewrite": after the file is opened (checked), overwrite its rows with one line longer than any line
 * may be, as a file changing under the replay would. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dualtrain_station.h"

int main(int argc, char **argv) {
    dt_device dev;
    dt_station_sample s;
    int rc, k;
    if (argc < 3) return fprintf(stderr, "usage: replay_dump FILE DT [COLUMNS|-] [UNITS|-]\n"), 2;
    if (dt_device_open_replay(&dev, argv[1], atof(argv[2]), argc > 3 && strcmp(argv[3], "-") ? argv[3] : NULL,
                              argc > 4 && strcmp(argv[4], "-") ? argv[4] : NULL))
        return fprintf(stderr, "%s\n", dev.err), 2;
    printf("# rate_hz %.17g rows %ld samples %ld\n", dev.rate_hz, dev.rows, dev.samples);
    if (argc > 5 && !strcmp(argv[5], "rewrite")) {
        FILE *f = fopen(argv[1], "r+");
        long i;
        if (!f) return 2;
        fseek(f, 200, SEEK_SET);
        for (i = 0; i < (1L << 21); i++) fputc('1', f);
        fclose(f);
    }
    while ((rc = dev.read(&dev, &s)) > 0) {
        printf("%.17g", s.t);
        for (k = 0; k < 3; k++) printf(",%.17g", s.expert[k]);
        for (k = 0; k < 3; k++) printf(",%.17g", s.trainee[k]);
        for (k = 0; k < 3; k++) printf(",%.17g", s.has_desired ? s.desired[k] : 0.0);
        printf("\n");
    }
    dev.close(&dev);
    return rc < 0 ? (fprintf(stderr, "%s\n", dev.err), 1) : 0;
}
