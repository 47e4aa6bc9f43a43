/* The station's replay of a recorded session (dualtrain_station.h).
 *
 * The file is the project's CSV recording, read by the rules of the Python reader (load_session in
 * shared_control/recording.py) and refused with its messages: comment lines (one "# units: m|cm|mm"), a header
 * naming t (or time), the consoles' x, y and z (a planar file, with no z column, gets z = 0) and optionally the
 * desired trajectory, then rows of numbers; a trainee or desired row of NaN is a missing sample.  A first pass
 * reads the whole file and refuses it before the session starts; the second streams it, one grid sample per
 * tick, resampled onto the station's period by linear interpolation as recording.resample does (a grid point
 * next to a missing sample is missing).  Memory: one line buffer, the header, and the intervals for the file's
 * rate (freed before the session starts).  tests/test_station_replay.py holds both readers to the same files. */
#define _POSIX_C_SOURCE 200809L
#include "dualtrain_station.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#define LINE_MAX_BYTES (1L << 20) /* recording.MAX_LINE_BYTES */
#define MAX_GAP_S 0.1             /* recording.MAX_GAP_S */
#define MAX_RESAMPLED 50000000.0  /* recording.MAX_RESAMPLED */
#define NCOL 10
#define BLANK " \t\n\r\v\f"

static const char *NAMES[NCOL] = {"t",         "expert_x",  "expert_y",  "expert_z",  "trainee_x",
                                  "trainee_y", "trainee_z", "desired_x", "desired_y", "desired_z"};
static const char *CONSOLE[3] = {"expert", "trainee", "desired"};
static const char *UNIT_NAMES[3] = {"m", "cm", "mm"}; /* recording.UNITS */
static const double UNIT_SCALE[3] = {1.0, 1e-2, 1e-3};

typedef struct {
    double t, v[3][3]; /* time; expert, trainee, desired */
    int miss[3];       /* a missing sample of that console (NaN in all three coordinates) */
} row;

typedef struct {
    FILE *f;
    char *buf;
    size_t len, consumed; /* the line's bytes; with its break */
    long line, offset;    /* lines read; bytes before this line (after a byte-order mark) */
    int ncols, col[NCOL], has_desired, planar;
    double scale, rate, t0, *vals;
    long n_out, k;
    row a, b;
    int have_b;
} replay_ctx;

static int say(dt_device *dev, const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(dev->err, sizeof dev->err, fmt, ap);
    va_end(ap);
    return -1;
}

/* The next line into buf without its break (\n, \r\n or \r, as the Python reader splits); 1, 0 at the end of
 * the file, -1 longer than LINE_MAX_BYTES. */
static int next_line(replay_ctx *r) {
    int c = getc(r->f);
    long extra = 0; /* bytes past LINE_MAX_BYTES: read, not kept */
    r->offset += (long)r->consumed;
    r->len = r->consumed = 0;
    if (c == EOF) return 0;
    for (; c != EOF && c != '\n' && c != '\r'; c = getc(r->f)) {
        if ((long)r->len == LINE_MAX_BYTES) extra++;
        else r->buf[r->len++] = (char)c;
    }
    r->consumed = r->len + (size_t)extra + (c != EOF);
    if (c == '\r') {
        if ((c = getc(r->f)) == '\n') r->consumed++;
        else if (c != EOF) ungetc(c, r->f);
    }
    r->buf[r->len] = 0;
    r->line++;
    return extra ? -1 : 1;
}

/* Python's reason for the first byte that is not UTF-8 (the decoder's own words); *at where it starts. */
static const char *utf8_error(const unsigned char *s, size_t n, int at_end, size_t *at) {
    size_t i = 0, j, need;
    while (i < n) {
        unsigned c = s[i], lo = 0x80, hi = 0xBF;
        if (c < 0x80) {
            i++;
            continue;
        }
        *at = i;
        if (c >= 0xC2 && c <= 0xDF) need = 1;
        else if (c >= 0xE0 && c <= 0xEF) need = 2, lo = c == 0xE0 ? 0xA0 : 0x80, hi = c == 0xED ? 0x9F : 0xBF;
        else if (c >= 0xF0 && c <= 0xF4) need = 3, lo = c == 0xF0 ? 0x90 : 0x80, hi = c == 0xF4 ? 0x8F : 0xBF;
        else return "invalid start byte";
        for (j = 1; j <= need; j++, lo = 0x80, hi = 0xBF) {
            if (i + j >= n) return at_end ? "unexpected end of data" : "invalid continuation byte";
            if (s[i + j] < lo || s[i + j] > hi) return "invalid continuation byte";
        }
        i += need + 1;
    }
    return NULL;
}

/* s..e without the blanks around it, terminated. */
static char *trim(char *s, char *e) {
    while (s < e && *s && strchr(BLANK, *s)) s++; /* (strchr finds a NUL in any string: not a blank) */
    while (e > s && e[-1] && strchr(BLANK, e[-1])) e--;
    *e = 0;
    return s;
}

/* s as Python's repr() writes it (ASCII; other bytes as they are); longer than `most` characters (0: no limit),
 * its first `most` and "...": how a refusal quotes a piece of the file (recording._shown). */
static const char *py_repr(const char *s, size_t most, char *out, size_t n) {
    char cut[64];
    size_t len, k, used = 0;
    char q;
    if (most && most < sizeof cut - 4 && strlen(s) > most) snprintf(cut, sizeof cut, "%.*s...", (int)most, s), s = cut;
    len = strlen(s);
    q = strchr(s, '\'') && !strchr(s, '"') ? '"' : '\'';
    out[used++] = q;
    for (k = 0; k < len && used + 8 < n; k++) { /* room for the longest escape and the closing quote */
        unsigned char c = (unsigned char)s[k];
        if (c == '\\' || c == (unsigned char)q) out[used++] = '\\', out[used++] = (char)c;
        else if (c == '\t') out[used++] = '\\', out[used++] = 't';
        else if (c == '\n') out[used++] = '\\', out[used++] = 'n';
        else if (c == '\r') out[used++] = '\\', out[used++] = 'r';
        else if (c < 0x20 || c == 0x7f) used += (size_t)snprintf(out + used, n - used, "\\x%02x", c);
        else if (c >= 0xC2 && c < 0xF0 && k + 1 < len) { /* a 2- or 3-byte character: escaped if not printable */
            unsigned u = c < 0xE0 ? (c & 0x1Fu) << 6 | ((unsigned char)s[k + 1] & 0x3Fu)
                                  : k + 2 < len ? (c & 0x0Fu) << 12 | ((unsigned char)s[k + 1] & 0x3Fu) << 6 |
                                                      ((unsigned char)s[k + 2] & 0x3Fu)
                                                : 0;
            size_t w = c < 0xE0 ? 2 : 3;
            if (u && (u <= 0xA0 || u == 0xAD || (u >= 0x2000 && u <= 0x200F) || (u >= 0x2028 && u <= 0x202F) ||
                      (u >= 0x205F && u <= 0x206F) || u == 0x3000 || u == 0xFEFF))
                used += (size_t)snprintf(out + used, n - used, u < 0x100 ? "\\x%02x" : "\\u%04x", u);
            else
                memcpy(out + used, s + k, w), used += w;
            k += w - 1;
        } else out[used++] = (char)c;
    }
    out[used++] = q;
    out[used] = 0;
    return out;
}

/* A field as the Python reader takes a number (no hex, no underscores, no nan(...)); 1 read, 0 not a number. */
static int number(char *s, double *v) {
    char *end;
    if (!*s || strpbrk(s, "xX_(")) return 0;
    *v = strtod(s, &end);
    return *end == 0;
}

/* What the first pass found: each kind of refusal's first occurrence, reported in the Python reader's order. */
typedef struct {
    char *header_line, **header, units[256];
    long nheader, rows, found_header, declared;
    char utf8[96], twice[256], dup_err[640], col_err[1024], row_err[320]; /* the first of each kind ("" none) */
    long ndup, nul_line, long_line, twice_line; /* names given twice; the lines of the first NUL byte, too long
                                                 * a line and second units (0 none) */
    long nonfinite_t, dup_t, back_t, bad[3];  /* the file line of the first (0 none) */
    double lo[3][3], hi[3][3], t_first, t_last, t_prev, gap, gap_t;
    long gap_at, nfinite[3];
    double *dts;
    long ndts, cap;
} scan;

/* The header's index of a column, after the user's map; -1 absent. */
static int find(const scan *sc, const int *map, const char *name) {
    int k;
    for (k = 0; k < NCOL; k++)
        if (map[k] >= 0 && !strcmp(name, NAMES[k])) return map[k];
    for (k = 0; k < sc->nheader; k++)
        if (!strcmp(sc->header[k], name)) return k;
    return -1;
}

static void first_names(const scan *sc, char *out, size_t n) {
    long k;
    size_t used = 0;
    out[0] = 0;
    for (k = 0; k < sc->nheader && k < 10 && used < n; k++) used += snprintf(out + used, n - used, "%s%s",
                                                                           k ? ", " : "", sc->header[k]);
}

static int cmp_name(const void *x, const void *y) { return strcmp(*(char *const *)x, *(char *const *)y); }
static int cmp_double(const void *x, const void *y) {
    double a = *(const double *)x, b = *(const double *)y;
    return (a > b) - (a < b);
}

/* The header: its names, refused when one appears twice (the names, sorted, as Python says them). */
static int read_header(dt_device *dev, replay_ctx *r, scan *sc, const char *path) {
    char *p, *e, **sorted;
    long k, n = 1, used = 0;
    for (p = r->buf; *p; p++) n += *p == ',';
    if (!(sc->header_line = malloc(r->len + 1)) || !(sc->header = malloc(n * sizeof *sc->header)) ||
        !(sorted = malloc(n * sizeof *sorted)))
        return say(dev, "%s: out of memory for the header", path);
    memcpy(sc->header_line, r->buf, r->len + 1);
    for (p = sc->header_line, k = 0; k < n; k++, p = e + 1) {
        e = strchr(p, ',');
        if (!e) e = p + strlen(p);
        sc->header[k] = trim(p, e);
        sorted[k] = sc->header[k];
    }
    sc->nheader = n;
    qsort(sorted, n, sizeof *sorted, cmp_name);
    for (k = 1; k < n; k++)
        if (!strcmp(sorted[k], sorted[k - 1]) && (k < 2 || strcmp(sorted[k - 1], sorted[k - 2]))) {
            if (sc->ndup < 10 && used < (long)sizeof sc->dup_err)
                used += snprintf(sc->dup_err + used, sizeof sc->dup_err - used, "%s%s", sc->ndup ? ", " : "",
                                 sorted[k]);
            else if (sc->ndup == 10 && used < (long)sizeof sc->dup_err)
                used += snprintf(sc->dup_err + used, sizeof sc->dup_err - used, ", ...");
            sc->ndup++;
        }
    free(sorted);
    r->ncols = (int)n;
    return 0;
}

#define MAP_MAX 32
typedef struct {
    char ours[32], theirs[256];
} map_entry;

/* "ours=theirs,..." split as recording.parse_column_map splits it (every comma, blanks trimmed, a name given twice:
 * the last holds); the count, or -1 with its message in err. */
static int split_map(const char *columns, map_entry *out, char *err, size_t n) {
    int count = 0, k, j;
    const char *item = columns;
    for (;;) {
        const char *end = strchr(item, ','), *eq;
        char text[320], q[400];
        if (!end) end = item + strlen(item);
        snprintf(text, sizeof text, "%.*s", (int)(end - item), item);
        eq = strchr(text, '=');
        if (eq) {
            char *o = text, *t = (char *)eq + 1;
            *(char *)eq = 0;
            o = trim(o, o + strlen(o));
            t = trim(t, t + strlen(t));
            if (*o && *t) {
                for (k = 0; k < NCOL && strcmp(o, NAMES[k]); k++) {}
                if (k == NCOL)
                    return snprintf(err, n, "column map: %s is not one of t, expert_x, expert_y, expert_z, trainee_x, "
                                    "trainee_y, trainee_z, desired_x, desired_y, desired_z",
                                    py_repr(o, 0, q, sizeof q)), -1;
                for (j = 0; j < count && strcmp(out[j].ours, o); j++) {}
                if (j == count && count == MAP_MAX) return snprintf(err, n, "column map: more than %d names", MAP_MAX), -1;
                snprintf(out[j].ours, sizeof out[j].ours, "%s", o);
                snprintf(out[j].theirs, sizeof out[j].theirs, "%s", t);
                count += j == count;
                if (!*end) return count;
                item = end + 1;
                continue;
            }
        }
        snprintf(text, sizeof text, "%.*s", (int)(end - item), item); /* the item as given */
        return snprintf(err, n, "column map: %s is not NAME=COLUMN (e.g. t=time,expert_x=ex)",
                        py_repr(text, 0, q, sizeof q)), -1;
    }
}

int dt_replay_check_columns(const char *columns, char *err, size_t n) {
    map_entry map[MAP_MAX];
    return columns && *columns && split_map(columns, map, err, n) < 0 ? -1 : 0;
}

/* The columns of t and each console after the user's map ("ours=theirs,..."); -1 with the reason. */
static int resolve(dt_device *dev, replay_ctx *r, const scan *sc, const char *path, const char *columns) {
    int map[NCOL], k, c, j;
    char names[512];
    first_names(sc, names, sizeof names);
    for (k = 0; k < NCOL; k++) map[k] = -1;
    if (columns && *columns) { /* checked already by dt_replay_check_columns */
        map_entry entries[MAP_MAX];
        char q[400];
        int count = split_map(columns, entries, dev->err, sizeof dev->err), e;
        for (e = 0; e < count; e++) {
            int at = find(sc, map, entries[e].theirs);
            if (at < 0)
                return say(dev, "%s: column map names %s for %s, but the header has %s", path,
                           py_repr(entries[e].theirs, 0, q, sizeof q), entries[e].ours, names);
            for (k = 0; k < NCOL; k++)
                if (!strcmp(entries[e].ours, NAMES[k])) map[k] = at;
        }
    }
    for (k = 0; k < NCOL; k++) r->col[k] = find(sc, map, NAMES[k]);
    if (r->col[0] < 0) r->col[0] = find(sc, map, "time");
    r->planar = r->col[3] < 0 && r->col[6] < 0 && r->col[9] < 0;
    if (r->col[0] < 0) return say(dev, "%s: missing column t (time, s); the header has %s", path, names);
    for (c = 0; c < 3; c++) {
        char missing[128] = "";
        int n_missing = 0, axes = r->planar ? 2 : 3;
        for (j = 0; j < axes; j++)
            if (r->col[1 + 3 * c + j] < 0)
                snprintf(missing + strlen(missing), sizeof missing - strlen(missing), "%s%s", n_missing++ ? ", " : "",
                         NAMES[1 + 3 * c + j]);
        if (c == 2 && n_missing == axes) break;
        if (n_missing)
            return say(dev, "%s: missing column(s) %s; the header has %s (map yours with columns=, --columns on the "
                       "command line)", path, missing, names);
    }
    r->has_desired = r->col[7] >= 0;
    return 0;
}

/* A data row's numbers (ncols of them) into vals, or the reason in sc->row_err. */
static int parse_row(replay_ctx *r, scan *sc, double *vals) {
    char *p = r->buf, *e;
    int k, nf = 1;
    for (e = p; *e; e++) nf += *e == ',';
    if (nf != r->ncols) {
        snprintf(sc->row_err, sizeof sc->row_err, "line %ld of the file has %d values, the header %d columns",
                 r->line, nf, r->ncols);
        return 0;
    }
    for (k = 0; k < nf; k++, p = e + 1) {
        char *field;
        e = strchr(p, ',');
        if (!e) e = p + strlen(p);
        field = trim(p, e);
        if (!number(field, &vals[k])) {
            char shown[256];
            snprintf(sc->row_err, sizeof sc->row_err, "line %ld of the file, column %d: %s is not a number", r->line,
                     k + 1, py_repr(field, 40, shown, sizeof shown));
            return 0;
        }
    }
    return 1;
}

/* A valid row's numbers as a row, scaled (z = 0 for a planar file; no desired: zeros). */
static void to_row(const replay_ctx *r, const double *vals, double scale, row *out) {
    int c, k;
    out->t = vals[r->col[0]];
    for (c = 0; c < 3; c++) {
        int nan = 0;
        for (k = 0; k < 3; k++) {
            int at = r->col[1 + 3 * c + k];
            out->v[c][k] = (c == 2 && !r->has_desired) || at < 0 ? 0.0 : vals[at] * scale;
            nan += isnan(out->v[c][k]) != 0;
        }
        out->miss[c] = c > 0 && nan == 3;
    }
}

/* A valid row's checks, in the order the Python reader makes them (the first of each kind kept). */
static void check_row(replay_ctx *r, scan *sc, const row *x) {
    int c, k;
    if (!isfinite(x->t)) {
        if (!sc->nonfinite_t) sc->nonfinite_t = r->line;
    } else if (sc->rows > 1 && isfinite(sc->t_prev)) {
        double d = x->t - sc->t_prev;
        if (d == 0 && !sc->dup_t) sc->dup_t = r->line;
        if (d < 0 && !sc->back_t) sc->back_t = r->line;
        if (d > sc->gap) sc->gap = d, sc->gap_at = sc->rows - 2, sc->gap_t = sc->t_prev;
        if (sc->ndts == sc->cap) {
            double *grown = realloc(sc->dts, (sc->cap = sc->cap ? 2 * sc->cap : 4096) * sizeof *grown);
            if (!grown) sc->cap = sc->ndts; /* the rate is then the median of what fitted */
            else sc->dts = grown;
        }
        if (sc->ndts < sc->cap) sc->dts[sc->ndts++] = d;
    }
    if (sc->rows == 1) sc->t_first = x->t;
    sc->t_prev = sc->t_last = x->t;
    for (c = 0; c < 2 + r->has_desired; c++) {
        int finite = 1;
        for (k = 0; k < 3; k++) finite &= isfinite(x->v[c][k]) != 0;
        if (!finite && !x->miss[c] && !sc->bad[c]) sc->bad[c] = r->line;
        if (finite)
            for (k = 0; k < 3; k++) {
                if (!sc->nfinite[c] || x->v[c][k] < sc->lo[c][k]) sc->lo[c][k] = x->v[c][k];
                if (!sc->nfinite[c] || x->v[c][k] > sc->hi[c][k]) sc->hi[c][k] = x->v[c][k];
            }
        sc->nfinite[c] += finite;
    }
}

/* Pass one: every line, every row; -1 at a line too long or out of memory (the reason said). */
static int scan_file(dt_device *dev, replay_ctx *r, scan *sc, const char *path, const char *columns, int *resolved) {
    double *vals = NULL;
    int rc;
    while ((rc = next_line(r)) != 0) {
        char *s;
        size_t at;
        if (rc < 0 && !sc->long_line) sc->long_line = r->line;
        const char *why = sc->utf8[0] ? NULL
                                      : utf8_error((unsigned char *)r->buf, r->len, r->consumed == r->len, &at);
        if (why) snprintf(sc->utf8, sizeof sc->utf8, "%s at byte %ld", why, r->offset + (long)at);
        if (!sc->nul_line && memchr(r->buf, 0, r->len)) sc->nul_line = r->line;
        s = trim(r->buf, r->buf + r->len);
        if (*s == '#') { /* "# key: value"; Python's partition: no colon is an empty value */
            char *colon = strchr(s + 1, ':'), *end = s + strlen(s), *value = end;
            if (colon) *colon = 0, value = trim(colon + 1, end);
            if (strcasecmp(trim(s + 1, colon ? colon : end), "units")) continue;
            if (!sc->declared++) snprintf(sc->units, sizeof sc->units, "%s", value);
            else if (strcmp(sc->units, value) && !sc->twice[0]) {
                sc->twice_line = r->line;
                char a[128], b[128];
                snprintf(sc->twice, sizeof sc->twice, "the file declares units twice (%s, then %s)",
                         py_repr(sc->units, 40, a, sizeof a), py_repr(value, 40, b, sizeof b));
            }
            continue;
        }
        if (!*s) continue;
        r->len = strlen(s);
        memmove(r->buf, s, r->len + 1);
        if (!sc->found_header) {
            sc->found_header = 1;
            if (read_header(dev, r, sc, path) || !(vals = malloc(r->ncols * sizeof *vals)))
                return free(vals), say(dev, "%s: out of memory", path);
            if (!(*resolved = resolve(dev, r, sc, path, columns) == 0))
                snprintf(sc->col_err, sizeof sc->col_err, "%s", dev->err);
            continue;
        }
        sc->rows++;
        if (!sc->ndup && !sc->row_err[0] && parse_row(r, sc, vals) && *resolved) {
            row x;
            to_row(r, vals, 1.0, &x);
            check_row(r, sc, &x);
        }
    }
    free(vals);
    return 0;
}

/* The first refusal of pass one, in the Python reader's order (load_session, then resample); 0 none. */
static int refusal(dt_device *dev, const replay_ctx *r, const scan *sc, const char *path, const char *units,
                   int resolved) {
    const char *unit = units && *units ? units : sc->declared && sc->units[0] ? sc->units : "m"; /* Python's `or` */
    char q1[320], q2[320];
    double extent = 0.0, n;
    int c, k;
    if (sc->utf8[0]) return say(dev, "%s: not a UTF-8 text file (%s)", path, sc->utf8);
    if (sc->nul_line)
        return say(dev, "%s: line %ld of the file holds a NUL byte (a damaged or binary file)", path, sc->nul_line);
    if (sc->long_line && (!sc->twice[0] || sc->long_line < sc->twice_line))
        return say(dev, "%s: line %ld is longer than %ld bytes", path, sc->long_line, LINE_MAX_BYTES);
    if (sc->twice[0]) return say(dev, "%s: %s", path, sc->twice);
    if (!sc->found_header) return say(dev, "%s: no header or data", path);
    if (sc->ndup) return say(dev, "%s: column(s) %s appear more than once in the header", path, sc->dup_err);
    if (!sc->rows) return say(dev, "%s: a header but no data rows", path);
    if (sc->row_err[0]) return say(dev, "%s: %s", path, sc->row_err);
    if (!resolved) return say(dev, "%s", sc->col_err);
    if (units && sc->declared && strcmp(units, sc->units))
        return say(dev, "%s: file declares units %s but %s was requested", path, py_repr(sc->units, 0, q1, sizeof q1),
                   py_repr(units, 0, q2, sizeof q2));
    if (sc->rows < 2)
        return say(dev, "%s: time must be a 1-D array of at least 2 samples, got shape (%ld,)", path, sc->rows);
    if (sc->nonfinite_t) return say(dev, "%s: time has non-finite values (first at line %ld of the file)", path,
                                    sc->nonfinite_t);
    if (sc->dup_t) return say(dev, "%s: duplicate time stamp at line %ld of the file", path, sc->dup_t);
    if (sc->back_t) return say(dev, "%s: time is not increasing at line %ld of the file", path, sc->back_t);
    for (c = 0; c < 2 + r->has_desired; c++)
        if (sc->bad[c])
            return say(dev, "%s: %s has non-finite values (first at line %ld of the file)%s", path, CONSOLE[c],
                       sc->bad[c], c ? " (a missing sample is NaN in all three coordinates)" : "");
    for (c = 0; c < 3; c++)
        for (k = 0; k < 3 && sc->nfinite[c]; k++)
            if (sc->hi[c][k] - sc->lo[c][k] > extent) extent = sc->hi[c][k] - sc->lo[c][k];
    if (!units && !sc->declared && extent > 0) { /* undeclared: metres only when nothing else is plausible */
        char which[64] = "";
        int n_ok = 0, metres = 0;
        for (k = 0; k < 3; k++)
            if (5e-3 <= extent * UNIT_SCALE[k] && extent * UNIT_SCALE[k] <= 2.0) {
                snprintf(which + strlen(which), sizeof which - strlen(which), "%s%s", n_ok++ ? " or " : "",
                         UNIT_NAMES[k]);
                metres = k == 0;
            }
        if (!(n_ok == 1 && metres))
            return say(dev, "%s: no units declared and the positions span %.4g (in the file's numbers): %s%s; "
                       "declare them with a '# units: mm' line or pass units= (--units on the command line)", path,
                       extent, n_ok ? "it could be " : "no unit makes it a hand's motion", which);
    }
    for (k = 0; k < 3 && strcmp(unit, UNIT_NAMES[k]); k++) {}
    if (k == 3) return say(dev, "%s: unknown unit %s; allowed: m, cm, mm", path, py_repr(unit, 40, q1, sizeof q1));
    if (sc->gap > MAX_GAP_S)
        return say(dev, "the recording has a gap of %.6g s after sample %ld (counting from 0; t = %.6g s), longer "
                   "than max_gap = %g s that resampling bridges; split the recording there or raise max_gap",
                   sc->gap, sc->gap_at, sc->gap_t, MAX_GAP_S);
    n = floor((sc->t_last - sc->t_first) * r->rate + 1e-9) + 1;
    if (n > MAX_RESAMPLED)
        return say(dev, "resampling %.6g s at %g Hz gives %.0f samples, more than %.0f", sc->t_last - sc->t_first,
                   r->rate, n, MAX_RESAMPLED);
    if (n < 2)
        return say(dev, "the recording lasts %.6g s: less than two samples at %g Hz", sc->t_last - sc->t_first,
                   r->rate);
    for (c = 1; c < 2 + r->has_desired; c++)
        if (!sc->nfinite[c])
            return say(dev, "the recording's %s has no usable sample (every row is NaN)", CONSOLE[c]);
    return 0;
}

static double unit_scale(const char *unit) { /* a unit refusal() accepted */
    int k;
    for (k = 0; k < 3 && strcmp(unit, UNIT_NAMES[k]); k++) {}
    return k < 3 ? UNIT_SCALE[k] : 1.0;
}

/* The next data row of pass two; 1, 0 at the end, -1 when it is not what pass one read (the file changed). */
static int next_row(replay_ctx *r, row *out) {
    int rc;
    while ((rc = next_line(r)) > 0) {
        char *s = trim(r->buf, r->buf + r->len), *p, *e;
        int k;
        if (!*s || *s == '#') continue;
        for (p = s, k = 0; k < r->ncols; k++) {
            int last = k == r->ncols - 1;
            char *next;
            e = strchr(p, ',');
            if (!last && !e) return -1; /* fewer values than the header */
            if (last && e) return -1;   /* more */
            if (last) e = p + strlen(p);
            next = e + 1; /* (trim ends the field at or before e) */
            if (!number(trim(p, e), &r->vals[k])) return -1;
            p = next;
        }
        to_row(r, r->vals, r->scale, out);
        return 1;
    }
    return rc < 0 ? -1 : 0;
}

static void replay_close(dt_device *dev) {
    replay_ctx *r = dev->ctx;
    if (!r) return;
    if (r->f) fclose(r->f);
    free(r->buf);
    free(r->vals);
    free(r);
    dev->ctx = NULL;
}

/* One grid sample: t0 + k/rate, linear between the rows around it (numpy's interp), missing next to a missing
 * row (recording.resample's rule: the row at or before it is missing, or the one after it and t is not on a row). */
static int replay_read(dt_device *dev, dt_station_sample *s) {
    replay_ctx *r = dev->ctx;
    double t;
    int c, k, exact;
    if (r->k >= r->n_out) return 0;
    t = r->t0 + (double)r->k / r->rate;
    r->k++;
    while (r->have_b && r->b.t <= t) {
        r->a = r->b;
        if ((r->have_b = next_row(r, &r->b)) < 0 || (r->have_b && !(r->b.t > r->a.t))) {
            snprintf(dev->err, sizeof dev->err, "the recording changed while it was replayed (line %ld)", r->line);
            return -1;
        }
    }
    exact = r->a.t == t;
    s->t = t;
    for (c = 0; c < 3; c++) {
        double *out = c == 0 ? s->expert : c == 1 ? s->trainee : s->desired;
        int miss = r->a.miss[c] || (r->have_b && r->b.miss[c] && !exact);
        for (k = 0; k < 3; k++) {
            double y0 = r->a.v[c][k], y1 = r->have_b ? r->b.v[c][k] : y0;
            if (miss) out[k] = NAN;
            else if (exact || !r->have_b) out[k] = y0;
            else out[k] = (y1 - y0) / (r->b.t - r->a.t) * (t - r->a.t) + y0; /* numpy's interp, term by term */
        }
    }
    s->has_desired = r->has_desired;
    return 1;
}

/* Where the file is not a readable regular file, or not a CSV, the Python reader's words. */
static int not_a_csv(dt_device *dev, const char *path) {
    struct stat st;
    const char *name = strrchr(path, '/'), *dot;
    name = name ? name + 1 : path;
    dot = strrchr(name, '.');
    if (stat(path, &st) != 0) return say(dev, "no session file at %s", path);
    if (!S_ISREG(st.st_mode)) return say(dev, "%s: not a file (a directory or a device)", path);
    if (access(path, R_OK) != 0) return say(dev, "%s: not readable (permission denied)", path);
    if (dot && dot != name && !strcasecmp(dot, ".npz"))
        return say(dev, "%s: the station replays CSV recordings; write this one as CSV (shared_control.recording."
                   "save_session, or dualtrain's own commands read it as it is)", path);
    if (!dot || dot == name || strcasecmp(dot, ".csv")) {
        char q[320], lower[256] = "";
        size_t k;
        for (k = 0; dot && dot != name && dot[k] && k + 1 < sizeof lower; k++)
            lower[k] = (char)(dot[k] >= 'A' && dot[k] <= 'Z' ? dot[k] - 'A' + 'a' : dot[k]);
        return say(dev, "%s: unknown file type %s; use .csv or .npz", path, py_repr(lower, 0, q, sizeof q));
    }
    return 0;
}

/* Open the file at its first data row (after a byte-order mark, the comments and the header). */
static int rewind_to_rows(replay_ctx *r) {
    rewind(r->f);
    r->line = r->offset = 0;
    r->len = r->consumed = 0;
    if (getc(r->f) != 0xEF || getc(r->f) != 0xBB || getc(r->f) != 0xBF) rewind(r->f);
    while (next_line(r) > 0) {
        char *s = trim(r->buf, r->buf + r->len);
        if (*s && *s != '#') return 0;
    }
    return -1;
}

int dt_device_open_replay(dt_device *dev, const char *path, double dt, const char *columns, const char *units) {
    replay_ctx *r;
    scan sc;
    int resolved = 0, rc;
    memset(dev, 0, sizeof *dev);
    if (not_a_csv(dev, path) || dt_replay_check_columns(columns, dev->err, sizeof dev->err)) return -1;
    if (!(r = calloc(1, sizeof *r)) || !(r->buf = malloc(LINE_MAX_BYTES + 1))) {
        free(r);
        return say(dev, "out of memory");
    }
    dev->ctx = r;
    dev->read = replay_read;
    dev->close = replay_close;
    r->rate = 1.0 / dt;
    if (!(r->f = fopen(path, "rb"))) {
        replay_close(dev);
        return say(dev, "%s: not readable (permission denied)", path);
    }
    setvbuf(r->f, NULL, _IOFBF, 1 << 20); /* few reads of the file once the loop runs */
    memset(&sc, 0, sizeof sc);
    if (getc(r->f) != 0xEF || getc(r->f) != 0xBB || getc(r->f) != 0xBF) rewind(r->f); /* a byte-order mark */
    rc = scan_file(dev, r, &sc, path, columns, &resolved);
    if (!rc) rc = refusal(dev, r, &sc, path, units, resolved);
    if (!rc) {
        const char *unit = units && *units ? units : sc.declared && sc.units[0] ? sc.units : "m";
        qsort(sc.dts, sc.ndts, sizeof *sc.dts, cmp_double);
        dev->rate_hz = 1.0 / (sc.ndts % 2 ? sc.dts[sc.ndts / 2] : (sc.dts[sc.ndts / 2 - 1] + sc.dts[sc.ndts / 2]) / 2);
        r->scale = unit_scale(unit);
        r->t0 = sc.t_first;
        r->n_out = (long)(floor((sc.t_last - sc.t_first) * r->rate + 1e-9) + 1);
        dev->samples = r->n_out;
        dev->rows = sc.rows;
        if (!(r->vals = malloc(r->ncols * sizeof *r->vals))) rc = say(dev, "out of memory");
        else if (rewind_to_rows(r) || next_row(r, &r->a) != 1 || (r->have_b = next_row(r, &r->b)) < 0)
            rc = say(dev, "%s: changed while it was read", path);
    }
    free(sc.header_line);
    free(sc.header);
    free(sc.dts);
    if (rc) replay_close(dev);
    return rc ? -1 : 0;
}
