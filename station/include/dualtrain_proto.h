/* dualtrain_proto: protocol v4 between the station (the 1 kHz loop) and the window-rate server.
 *
 * Every datagram is a 24-byte header, a payload of a size fixed by its kind, and a 32-byte tag,
 * HMAC-SHA256 of everything before it under a key of its role (see "keys" below).  All fields little-endian.
 *
 *   offset  size  field
 *   0       2     magic "DT"
 *   2       1     version (4)
 *   3       1     kind (DT_PROTO_HELLO ... DT_PROTO_BYE)
 *   4       4     uint32 payload bytes
 *   8       8     uint64 session id (chosen by the station at start)
 *   16      8     uint64 sequence number, per sender, from 1, strictly increasing
 *   24      n     payload
 *   24 + n  32    HMAC-SHA256(key, bytes 0 .. 24 + n)
 *
 * A receiver opens a datagram (dt_proto_open) only if its size, magic, version and kind are right,
 * the kind is one it takes from that peer, the tag verifies (compared in constant time), the session
 * is its own and the sequence number is new within a 64-packet replay window; anything else is dropped
 * with a reason and counted, never acted on.  The replay window advances only on an authentic packet.
 *
 * Keys (HKDF-SHA256, RFC 5869; K is the long-term key of the key file, never used as a MAC key itself):
 *   PRK0 = Extract(salt "dualtrain protocol 4", K); K_hello = Expand(PRK0, "hello station to server");
 *   K_challenge = Expand(PRK0, "challenge server to station").
 *   The handshake: HELLO (settings, the station's fresh nonce; K_hello) -> CHALLENGE (the nonce echoed, the
 *   server's fresh nonce and its cookie; K_challenge) or REFUSE (why, the nonce echoed; K_challenge) -> ANSWER
 *   (the HELLO's and the CHALLENGE's payloads; K_up) -> ACCEPT (the server's nonce; K_down): bound.  The station's
 *   loop starts only then; without an ACCEPT it says HELLO again with a new nonce.  The session's keys come from
 *   both nonces, through the
 *   transcript T = SHA-256(HELLO payload || CHALLENGE payload):
 *   PRK = Extract(salt T, K); K_up = Expand(PRK, "session station to server") for TELEMETRY, ACK, BYE, ANSWER;
 *   K_down = Expand(PRK, "session server to station") for DECISION.  A datagram recorded in another session is
 *   under other keys: forged here.
 *
 * C99, libc only; no allocation; the same code is bound into Python (cffi) for the cross-checks.
 */
#ifndef DUALTRAIN_PROTO_H
#define DUALTRAIN_PROTO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define DT_PROTO_VERSION 4 /* 3: HELLO carries the whole settings block; REFUSE. 4: the handshake, session keys */
#define DT_PROTO_HEADER_BYTES 24
#define DT_PROTO_TAG_BYTES 32
#define DT_PROTO_KEY_BYTES 32
#define DT_PROTO_NONCE_BYTES 32
#define DT_PROTO_COOKIE_BYTES 16
#define DT_PROTO_CHALLENGE_LIFETIME_S 2.0 /* a CHALLENGE may be answered this long (the server's cookie) */
#define DT_PROTO_SEQ_JUMP 1048576ULL /* a sequence number further ahead of the highest seen is refused */
#define DT_PROTO_MAX_BATCH 10     /* samples per telemetry datagram at most */
#define DT_PROTO_SAMPLE_BYTES 96  /* one telemetry sample record */
#define DT_PROTO_MAX_DATAGRAM 1032 /* header + the largest payload (16 + 10 x 96) + tag */
#define DT_PROTO_HELLO_BYTES 168
#define DT_PROTO_CHALLENGE_BYTES 88

/* Kinds (the direction is part of the kind: a receiver names the kinds it takes) */
#define DT_PROTO_HELLO 1     /* station -> server: a session starts; its settings block and nonce (168 bytes) */
#define DT_PROTO_TELEMETRY 2 /* station -> server: a batch of 1..10 samples (16 + 96 n bytes) */
#define DT_PROTO_DECISION 3  /* server -> station: one decision for a window (48 bytes) */
#define DT_PROTO_ACK 4       /* station -> server: a decision applied, expired or refused (24 bytes) */
#define DT_PROTO_BYE 5       /* station -> server: the session ended; its summary (32 bytes) */
#define DT_PROTO_REFUSE 6    /* server -> station: the session is refused, why, the HELLO's nonce (96 bytes) */
#define DT_PROTO_CHALLENGE 7 /* server -> station: the HELLO's nonce, the server's nonce and cookie (88 bytes) */
#define DT_PROTO_ANSWER 8    /* station -> server: the HELLO's and the CHALLENGE's payloads, under K_up (256) */
#define DT_PROTO_ACCEPT 9    /* server -> station: the session is bound; the server's nonce, under K_down (32) */
#define DT_PROTO_KINDS 9     /* the highest kind */
#define DT_PROTO_REASON_BYTES 56 /* the text of a REFUSE (UTF-8, NUL-padded) */

/* dt_proto_open's verdicts: OK, or why the datagram was dropped */
#define DT_PROTO_OK 0
#define DT_PROTO_TRUNCATED 1     /* shorter or longer than its kind's size */
#define DT_PROTO_MALFORMED 2     /* magic, version, kind or a count out of range */
#define DT_PROTO_UNEXPECTED 3    /* a kind this receiver does not take from its peer */
#define DT_PROTO_FORGED 4        /* the tag does not verify under the kind's key */
#define DT_PROTO_WRONG_SESSION 5 /* authentic, but for another session */
#define DT_PROTO_REPLAYED 6      /* authentic, but its sequence number was seen, is older than the window, or
                                  * lies more than DT_PROTO_SEQ_JUMP ahead of the highest */
#define DT_PROTO_REASONS 7

/* Acknowledgement status */
#define DT_PROTO_ACK_APPLIED 0
#define DT_PROTO_ACK_EXPIRED 1 /* arrived after its valid-until tick */
#define DT_PROTO_ACK_REFUSED 2 /* not finite, or the station no longer takes decisions (stopped, takeover) */

/* SHA-256 (FIPS 180-4) of n bytes. */
void dt_sha256(const uint8_t *msg, size_t n, uint8_t out[32]);
/* HMAC-SHA256 (RFC 2104) of n bytes under a key of any length. */
void dt_hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t n, uint8_t out[32]);
/* 1 when the 32-byte tags are equal, in time independent of where they differ. */
int dt_proto_tag_equal(const uint8_t a[32], const uint8_t b[32]);
/* HKDF-SHA256 (RFC 5869): Extract, and Expand to len <= 255 * 32 bytes with info of at most 128 bytes
 * (returns 0, or -1 when either is too long). */
void dt_hkdf_extract(const uint8_t *salt, size_t salt_len, const uint8_t *ikm, size_t ikm_len, uint8_t prk[32]);
int dt_hkdf_expand(const uint8_t prk[32], const uint8_t *info, size_t info_len, uint8_t *out, size_t len);
/* The handshake's keys from the long-term key (see "keys" at the top). */
void dt_proto_handshake_keys(const uint8_t key[32], uint8_t hello_key[32], uint8_t challenge_key[32]);
/* A session's keys from the long-term key and the HELLO's (168 bytes) and the CHALLENGE's (88 bytes) payloads. */
void dt_proto_session_keys(const uint8_t key[32], const uint8_t *hello_payload, const uint8_t *challenge_payload,
                           uint8_t up[32], uint8_t down[32]);
/* A key file's text (n bytes): exactly 64 hex digits, then nothing or one line end ("\n" or "\r\n").  Returns 1
 * and the key, or 0 for anything else (the one grammar of the station's and the Python side's readers). */
int dt_proto_parse_key(const char *text, size_t n, uint8_t key[32]);

/* The sequence numbers seen from one peer: the highest, and a bitmap of the 64 below and at it. */
typedef struct {
    uint64_t highest;
    uint64_t seen;
} dt_proto_replay;

/* A datagram's header, as opened. */
typedef struct {
    int kind;
    uint32_t payload_bytes;
    uint64_t session;
    uint64_t seq;
} dt_proto_header;

/* The payload size of a kind (for TELEMETRY, of a batch of `count` samples); 0 for an unknown kind. */
uint32_t dt_proto_payload_bytes(int kind, int count);
/* Write a datagram of `kind` into buf (capacity cap): header, payload (n bytes), tag. Returns its size,
 * or 0 when it does not fit or n is not the kind's size. */
size_t dt_proto_seal(uint8_t *buf, size_t cap, int kind, uint64_t session, uint64_t seq, const uint8_t *payload,
                     uint32_t n, const uint8_t key[32]);
/* Check a received datagram (see the top of this file); on DT_PROTO_OK, *hdr is filled, *payload points into
 * buf, and the replay window has taken its sequence number.  kinds_mask: bit k set = kind k is taken. */
int dt_proto_open(const uint8_t *buf, size_t len, const uint8_t key[32], uint64_t session, unsigned kinds_mask,
                  dt_proto_replay *replay, dt_proto_header *hdr, const uint8_t **payload);

/* The payloads, as structs; dt_proto_put_* write one (returns its size), dt_proto_get_* read one
 * (returns 0, or DT_PROTO_MALFORMED for a size or count out of range). */
typedef struct {
    double dt;               /* sample interval (s) */
    uint32_t window_samples; /* samples per decision window */
    uint32_t reference;      /* 0: the expert is the reference; 1: a desired trajectory */
    double rmse_limit;       /* epsilon (m) */
    double max_authority;    /* zeta */
    double rate_limit;       /* largest increase of omega per second (1/s) */
    uint32_t batch;          /* samples per telemetry datagram */
    uint32_t reserved;
    /* the rest of the settings block (protocol 3): the continuity contract, the workspace box, the time-outs */
    double v_max, a_max, step_max, d_rate_max, d_band; /* m/s, m/s^2, m/s, m/s, m */
    uint32_t bridge_samples;
    uint32_t reserved2;
    double workspace[3];     /* half-widths of the consoles' box (m) */
    double decision_timeout; /* s into a window without a decision: the expert alone */
    double server_timeout;   /* s without an authentic datagram from the server: expert only to the end */
    uint8_t nonce[DT_PROTO_NONCE_BYTES]; /* the station's, fresh for the session (protocol 4) */
} dt_proto_hello;

typedef struct {
    double t;           /* station time of the sample (s) */
    double expert[3];   /* X_E (m) */
    double trainee[3];  /* X_T as fused (the screen's held deviation added to X_E) (m) */
    double reference[3]; /* X_ref (m) */
    double omega;       /* the authority applied */
    uint32_t flags;     /* the core's DT_RT_* flags of the tick */
    uint32_t events;    /* watchdog events: expert | trainee << 8 */
} dt_proto_sample;

typedef struct {
    uint64_t first_tick; /* the station tick of samples[0] */
    uint32_t count;      /* 1 .. DT_PROTO_MAX_BATCH */
    uint32_t reserved;
    dt_proto_sample samples[DT_PROTO_MAX_BATCH];
} dt_proto_telemetry;

typedef struct {
    uint64_t window;           /* the window it is for */
    double omega_target;       /* the filtered target, zeta * action, in [0, zeta] */
    double proposed;           /* the agent's own proposal (before the filter) */
    double skill;              /* the server's online skill estimate */
    uint64_t valid_until_tick; /* the station ignores it after this tick */
    uint32_t filter_flags;     /* 1: the predictive filter changed the proposal */
    uint32_t reserved;
} dt_proto_decision;

typedef struct {
    uint64_t window;
    uint64_t decision_seq; /* the sequence number of the decision acknowledged */
    uint32_t status;       /* DT_PROTO_ACK_* */
    uint32_t reserved;
} dt_proto_ack;

typedef struct {
    uint64_t ticks;
    uint64_t windows;
    double mean_omega;
    uint32_t stop_reason; /* 0 the consoles ended, 1 the server went silent, 2 an expert fault, 3 asked */
    uint32_t violations;  /* windows whose RMSE exceeded epsilon */
} dt_proto_bye;

size_t dt_proto_put_hello(uint8_t *out, const dt_proto_hello *m);
int dt_proto_get_hello(const uint8_t *in, uint32_t n, dt_proto_hello *m);
size_t dt_proto_put_telemetry(uint8_t *out, const dt_proto_telemetry *m);
int dt_proto_get_telemetry(const uint8_t *in, uint32_t n, dt_proto_telemetry *m);
size_t dt_proto_put_decision(uint8_t *out, const dt_proto_decision *m);
int dt_proto_get_decision(const uint8_t *in, uint32_t n, dt_proto_decision *m);
size_t dt_proto_put_ack(uint8_t *out, const dt_proto_ack *m);
int dt_proto_get_ack(const uint8_t *in, uint32_t n, dt_proto_ack *m);
size_t dt_proto_put_bye(uint8_t *out, const dt_proto_bye *m);
int dt_proto_get_bye(const uint8_t *in, uint32_t n, dt_proto_bye *m);

typedef struct {
    uint32_t code;                        /* 1: settings that disagree with the server's rig; 2: out of range */
    uint32_t reserved;
    char reason[DT_PROTO_REASON_BYTES];   /* what, in words (NUL-terminated when shorter) */
    uint8_t echo[DT_PROTO_NONCE_BYTES];   /* the refused HELLO's nonce */
} dt_proto_refuse;

size_t dt_proto_put_refuse(uint8_t *out, const dt_proto_refuse *m);
int dt_proto_get_refuse(const uint8_t *in, uint32_t n, dt_proto_refuse *m);

typedef struct {
    uint8_t echo[DT_PROTO_NONCE_BYTES];     /* the HELLO's nonce: this challenge answers that HELLO */
    uint8_t nonce[DT_PROTO_NONCE_BYTES];    /* the server's, fresh */
    uint64_t issued;                        /* the server's clock (ms), opaque to the station */
    uint8_t cookie[DT_PROTO_COOKIE_BYTES];  /* the server's MAC over the rest, under a secret of its own */
} dt_proto_challenge;

size_t dt_proto_put_challenge(uint8_t *out, const dt_proto_challenge *m);
int dt_proto_get_challenge(const uint8_t *in, uint32_t n, dt_proto_challenge *m);

#ifdef __cplusplus
}
#endif

#endif
