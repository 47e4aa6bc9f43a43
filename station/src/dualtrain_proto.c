/* Protocol v4: SHA-256, HMAC-SHA256, HKDF-SHA256, the handshake's keys, sealing and opening datagrams, the
 * payload codecs and the key file's grammar.  See dualtrain_proto.h.  Written from FIPS 180-4 (SHA-256),
 * RFC 2104 (HMAC) and RFC 5869 (HKDF); checked against RFC 4231's and RFC 5869's test cases and against
 * Python's hashlib/hmac by the test suite. */
#include "dualtrain_proto.h"

#include <string.h>

/* ---- SHA-256 ---------------------------------------------------------------------------------- */

typedef struct {
    uint32_t h[8];
    uint8_t block[64];
    size_t fill;
    uint64_t bytes;
} sha256_ctx;

static const uint32_t K[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u, 0xab1c5ed5u,
    0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu, 0x9bdc06a7u, 0xc19bf174u,
    0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu, 0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau,
    0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u, 0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u,
    0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu, 0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u,
    0xa2bfe8a1u, 0xa81a664bu, 0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u,
    0x19a4c116u, 0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u, 0xc67178f2u,
};

static uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

static void compress(uint32_t h[8], const uint8_t p[64]) {
    uint32_t w[64], a, b, c, d, e, f, g, hh, t1, t2;
    int i;
    for (i = 0; i < 16; i++)
        w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 | (uint32_t)p[4 * i + 2] << 8 | p[4 * i + 3];
    for (i = 16; i < 64; i++) {
        uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5], g = h[6], hh = h[7];
    for (i = 0; i < 64; i++) {
        t1 = hh + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) + K[i] + w[i];
        t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
        hh = g, g = f, f = e, e = d + t1, d = c, c = b, b = a, a = t1 + t2;
    }
    h[0] += a, h[1] += b, h[2] += c, h[3] += d, h[4] += e, h[5] += f, h[6] += g, h[7] += hh;
}

static void sha_init(sha256_ctx *s) {
    static const uint32_t H0[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(s->h, H0, sizeof H0);
    s->fill = 0;
    s->bytes = 0;
}

static void sha_update(sha256_ctx *s, const uint8_t *p, size_t n) {
    s->bytes += n;
    while (n > 0) {
        size_t take = 64 - s->fill < n ? 64 - s->fill : n;
        memcpy(s->block + s->fill, p, take);
        s->fill += take;
        p += take;
        n -= take;
        if (s->fill == 64) {
            compress(s->h, s->block);
            s->fill = 0;
        }
    }
}

static void sha_final(sha256_ctx *s, uint8_t out[32]) {
    uint64_t bits = s->bytes * 8u;
    uint8_t pad = 0x80, zero = 0, len[8];
    int i;
    sha_update(s, &pad, 1);
    while (s->fill != 56) sha_update(s, &zero, 1);
    for (i = 0; i < 8; i++) len[i] = (uint8_t)(bits >> (56 - 8 * i)); /* big-endian length in bits */
    sha_update(s, len, 8);
    for (i = 0; i < 8; i++) {
        out[4 * i] = (uint8_t)(s->h[i] >> 24);
        out[4 * i + 1] = (uint8_t)(s->h[i] >> 16);
        out[4 * i + 2] = (uint8_t)(s->h[i] >> 8);
        out[4 * i + 3] = (uint8_t)s->h[i];
    }
}

void dt_sha256(const uint8_t *msg, size_t n, uint8_t out[32]) {
    sha256_ctx s;
    sha_init(&s);
    sha_update(&s, msg, n);
    sha_final(&s, out);
}

void dt_hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t n, uint8_t out[32]) {
    uint8_t k[64], pad[64], inner[32];
    sha256_ctx s;
    int i;
    memset(k, 0, sizeof k);
    if (key_len > 64) /* a long key is hashed first (RFC 2104) */
        dt_sha256(key, key_len, k);
    else if (key_len > 0)
        memcpy(k, key, key_len);
    for (i = 0; i < 64; i++) pad[i] = k[i] ^ 0x36;
    sha_init(&s);
    sha_update(&s, pad, 64);
    sha_update(&s, msg, n);
    sha_final(&s, inner);
    for (i = 0; i < 64; i++) pad[i] = k[i] ^ 0x5c;
    sha_init(&s);
    sha_update(&s, pad, 64);
    sha_update(&s, inner, 32);
    sha_final(&s, out);
}

int dt_proto_tag_equal(const uint8_t a[32], const uint8_t b[32]) {
    unsigned diff = 0;
    int i;
    for (i = 0; i < 32; i++) diff |= (unsigned)(a[i] ^ b[i]);
    return diff == 0;
}

/* ---- HKDF-SHA256 (RFC 5869) and the protocol's keys ------------------------------------------- */

void dt_hkdf_extract(const uint8_t *salt, size_t salt_len, const uint8_t *ikm, size_t ikm_len, uint8_t prk[32]) {
    static const uint8_t zeros[32] = {0};
    if (salt_len == 0) salt = zeros, salt_len = 32; /* no salt: HashLen zero bytes (RFC 5869, 2.2) */
    dt_hmac_sha256(salt, salt_len, ikm, ikm_len, prk); /* PRK = HMAC(salt, IKM) */
}

int dt_hkdf_expand(const uint8_t prk[32], const uint8_t *info, size_t info_len, uint8_t *out, size_t len) {
    uint8_t block[32 + 128 + 1], t[32];
    size_t done = 0, used = 0;
    unsigned i;
    if (info_len > 128 || len == 0 || len > 255u * 32u) return -1;
    for (i = 1; done < len; i++) { /* T(i) = HMAC(PRK, T(i-1) || info || i) */
        size_t take = len - done < 32 ? len - done : 32;
        if (info_len) memcpy(block + used, info, info_len); /* (info may be NULL when empty) */
        block[used + info_len] = (uint8_t)i;
        dt_hmac_sha256(prk, 32, block, used + info_len + 1, t);
        memcpy(out + done, t, take);
        memcpy(block, t, 32);
        used = 32;
        done += take;
    }
    return 0;
}

static void expand32(const uint8_t prk[32], const char *info, uint8_t out[32]) {
    (void)dt_hkdf_expand(prk, (const uint8_t *)info, strlen(info), out, 32);
}

void dt_proto_handshake_keys(const uint8_t key[32], uint8_t hello_key[32], uint8_t challenge_key[32]) {
    static const char salt[] = "dualtrain protocol 4";
    uint8_t prk[32];
    dt_hkdf_extract((const uint8_t *)salt, sizeof salt - 1, key, 32, prk);
    expand32(prk, "hello station to server", hello_key);
    expand32(prk, "challenge server to station", challenge_key);
}

void dt_proto_session_keys(const uint8_t key[32], const uint8_t *hello_payload, const uint8_t *challenge_payload,
                           uint8_t up[32], uint8_t down[32]) {
    uint8_t transcript[DT_PROTO_HELLO_BYTES + DT_PROTO_CHALLENGE_BYTES], t[32], prk[32];
    memcpy(transcript, hello_payload, DT_PROTO_HELLO_BYTES);
    memcpy(transcript + DT_PROTO_HELLO_BYTES, challenge_payload, DT_PROTO_CHALLENGE_BYTES);
    dt_sha256(transcript, sizeof transcript, t); /* T = SHA-256(HELLO payload || CHALLENGE payload) */
    dt_hkdf_extract(t, 32, key, 32, prk);
    expand32(prk, "session station to server", up);
    expand32(prk, "session server to station", down);
}

static int hex_digit(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

int dt_proto_parse_key(const char *text, size_t n, uint8_t key[32]) {
    size_t k;
    if (n == 65 && text[64] == '\n') n = 64;
    else if (n == 66 && text[64] == '\r' && text[65] == '\n') n = 64;
    if (n != 64) return 0;
    for (k = 0; k < 32; k++) {
        int hi = hex_digit(text[2 * k]), lo = hex_digit(text[2 * k + 1]);
        if (hi < 0 || lo < 0) return 0;
        key[k] = (uint8_t)(hi << 4 | lo);
    }
    return 1;
}

/* ---- little-endian fields --------------------------------------------------------------------- */

static void put_u32(uint8_t *p, uint32_t v) {
    int i;
    for (i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static void put_u64(uint8_t *p, uint64_t v) {
    int i;
    for (i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static void put_f64(uint8_t *p, double x) {
    uint64_t v;
    memcpy(&v, &x, 8); /* IEEE 754 binary64, as every platform the station runs on */
    put_u64(p, v);
}

static uint32_t get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t get_u64(const uint8_t *p) {
    uint64_t v = 0;
    int i;
    for (i = 7; i >= 0; i--) v = v << 8 | p[i];
    return v;
}

static double get_f64(const uint8_t *p) {
    uint64_t v = get_u64(p);
    double x;
    memcpy(&x, &v, 8);
    return x;
}

/* ---- datagrams -------------------------------------------------------------------------------- */

uint32_t dt_proto_payload_bytes(int kind, int count) {
    switch (kind) {
    case DT_PROTO_HELLO: return DT_PROTO_HELLO_BYTES;
    case DT_PROTO_TELEMETRY:
        return count >= 1 && count <= DT_PROTO_MAX_BATCH ? 16u + (uint32_t)DT_PROTO_SAMPLE_BYTES * (uint32_t)count : 0;
    case DT_PROTO_DECISION: return 48;
    case DT_PROTO_ACK: return 24;
    case DT_PROTO_BYE: return 32;
    case DT_PROTO_REFUSE: return 96;
    case DT_PROTO_CHALLENGE: return DT_PROTO_CHALLENGE_BYTES;
    case DT_PROTO_ANSWER: return DT_PROTO_HELLO_BYTES + DT_PROTO_CHALLENGE_BYTES;
    case DT_PROTO_ACCEPT: return DT_PROTO_NONCE_BYTES;
    default: return 0;
    }
}

static int size_ok(int kind, uint32_t n) {
    if (kind == DT_PROTO_TELEMETRY)
        return n >= 16u + DT_PROTO_SAMPLE_BYTES && n <= 16u + DT_PROTO_SAMPLE_BYTES * DT_PROTO_MAX_BATCH &&
               (n - 16u) % DT_PROTO_SAMPLE_BYTES == 0;
    return n != 0 && n == dt_proto_payload_bytes(kind, 0);
}

size_t dt_proto_seal(uint8_t *buf, size_t cap, int kind, uint64_t session, uint64_t seq, const uint8_t *payload,
                     uint32_t n, const uint8_t key[32]) {
    size_t total = DT_PROTO_HEADER_BYTES + (size_t)n + DT_PROTO_TAG_BYTES;
    if (!size_ok(kind, n) || total > cap) return 0;
    buf[0] = 'D';
    buf[1] = 'T';
    buf[2] = DT_PROTO_VERSION;
    buf[3] = (uint8_t)kind;
    put_u32(buf + 4, n);
    put_u64(buf + 8, session);
    put_u64(buf + 16, seq);
    memmove(buf + DT_PROTO_HEADER_BYTES, payload, n);
    dt_hmac_sha256(key, DT_PROTO_KEY_BYTES, buf, DT_PROTO_HEADER_BYTES + (size_t)n, buf + DT_PROTO_HEADER_BYTES + n);
    return total;
}

/* Would the replay window take seq?  (It is updated only once the datagram proved authentic.) */
static int replay_fresh(const dt_proto_replay *r, uint64_t seq) {
    if (seq == 0) return 0;
    if (seq > r->highest) return seq - r->highest <= DT_PROTO_SEQ_JUMP; /* no sender skips a million numbers */
    if (r->highest - seq >= 64) return 0;
    return !((r->seen >> (r->highest - seq)) & 1u);
}

static void replay_take(dt_proto_replay *r, uint64_t seq) {
    if (seq > r->highest) {
        uint64_t shift = seq - r->highest;
        r->seen = shift >= 64 ? 0 : r->seen << shift;
        r->highest = seq;
        r->seen |= 1u;
    } else {
        r->seen |= (uint64_t)1 << (r->highest - seq);
    }
}

int dt_proto_open(const uint8_t *buf, size_t len, const uint8_t key[32], uint64_t session, unsigned kinds_mask,
                  dt_proto_replay *replay, dt_proto_header *hdr, const uint8_t **payload) {
    uint8_t tag[32];
    uint32_t n;
    int kind;
    if (len < DT_PROTO_HEADER_BYTES + DT_PROTO_TAG_BYTES) return DT_PROTO_TRUNCATED;
    if (buf[0] != 'D' || buf[1] != 'T' || buf[2] != DT_PROTO_VERSION) return DT_PROTO_MALFORMED;
    kind = buf[3];
    if (kind < DT_PROTO_HELLO || kind > DT_PROTO_KINDS) return DT_PROTO_MALFORMED;
    n = get_u32(buf + 4);
    if (!size_ok(kind, n)) return DT_PROTO_MALFORMED;
    if (len != DT_PROTO_HEADER_BYTES + (size_t)n + DT_PROTO_TAG_BYTES) return DT_PROTO_TRUNCATED;
    if (!((kinds_mask >> kind) & 1u)) return DT_PROTO_UNEXPECTED;
    dt_hmac_sha256(key, DT_PROTO_KEY_BYTES, buf, DT_PROTO_HEADER_BYTES + (size_t)n, tag);
    if (!dt_proto_tag_equal(tag, buf + DT_PROTO_HEADER_BYTES + n)) return DT_PROTO_FORGED;
    hdr->kind = kind;
    hdr->payload_bytes = n;
    hdr->session = get_u64(buf + 8);
    hdr->seq = get_u64(buf + 16);
    if (hdr->session != session) return DT_PROTO_WRONG_SESSION;
    if (!replay_fresh(replay, hdr->seq)) return DT_PROTO_REPLAYED;
    replay_take(replay, hdr->seq);
    *payload = buf + DT_PROTO_HEADER_BYTES;
    return DT_PROTO_OK;
}

/* ---- payloads --------------------------------------------------------------------------------- */

size_t dt_proto_put_hello(uint8_t *o, const dt_proto_hello *m) {
    put_f64(o, m->dt);
    put_u32(o + 8, m->window_samples);
    put_u32(o + 12, m->reference);
    put_f64(o + 16, m->rmse_limit);
    put_f64(o + 24, m->max_authority);
    put_f64(o + 32, m->rate_limit);
    put_u32(o + 40, m->batch);
    put_u32(o + 44, m->reserved);
    put_f64(o + 48, m->v_max);
    put_f64(o + 56, m->a_max);
    put_f64(o + 64, m->step_max);
    put_f64(o + 72, m->d_rate_max);
    put_f64(o + 80, m->d_band);
    put_u32(o + 88, m->bridge_samples);
    put_u32(o + 92, m->reserved2);
    put_f64(o + 96, m->workspace[0]);
    put_f64(o + 104, m->workspace[1]);
    put_f64(o + 112, m->workspace[2]);
    put_f64(o + 120, m->decision_timeout);
    put_f64(o + 128, m->server_timeout);
    memcpy(o + 136, m->nonce, DT_PROTO_NONCE_BYTES);
    return DT_PROTO_HELLO_BYTES;
}

int dt_proto_get_hello(const uint8_t *i, uint32_t n, dt_proto_hello *m) {
    if (n != DT_PROTO_HELLO_BYTES) return DT_PROTO_MALFORMED;
    m->dt = get_f64(i);
    m->window_samples = get_u32(i + 8);
    m->reference = get_u32(i + 12);
    m->rmse_limit = get_f64(i + 16);
    m->max_authority = get_f64(i + 24);
    m->rate_limit = get_f64(i + 32);
    m->batch = get_u32(i + 40);
    m->reserved = get_u32(i + 44);
    m->v_max = get_f64(i + 48);
    m->a_max = get_f64(i + 56);
    m->step_max = get_f64(i + 64);
    m->d_rate_max = get_f64(i + 72);
    m->d_band = get_f64(i + 80);
    m->bridge_samples = get_u32(i + 88);
    m->reserved2 = get_u32(i + 92);
    m->workspace[0] = get_f64(i + 96);
    m->workspace[1] = get_f64(i + 104);
    m->workspace[2] = get_f64(i + 112);
    m->decision_timeout = get_f64(i + 120);
    m->server_timeout = get_f64(i + 128);
    memcpy(m->nonce, i + 136, DT_PROTO_NONCE_BYTES);
    return 0;
}

size_t dt_proto_put_telemetry(uint8_t *o, const dt_proto_telemetry *m) {
    uint32_t j, k, count = m->count > DT_PROTO_MAX_BATCH ? DT_PROTO_MAX_BATCH : m->count;
    put_u64(o, m->first_tick);
    put_u32(o + 8, count);
    put_u32(o + 12, m->reserved);
    for (j = 0; j < count; j++) {
        const dt_proto_sample *s = &m->samples[j];
        uint8_t *p = o + 16 + DT_PROTO_SAMPLE_BYTES * j;
        put_f64(p, s->t);
        for (k = 0; k < 3; k++) {
            put_f64(p + 8 + 8 * k, s->expert[k]);
            put_f64(p + 32 + 8 * k, s->trainee[k]);
            put_f64(p + 56 + 8 * k, s->reference[k]);
        }
        put_f64(p + 80, s->omega);
        put_u32(p + 88, s->flags);
        put_u32(p + 92, s->events);
    }
    return 16u + DT_PROTO_SAMPLE_BYTES * count;
}

int dt_proto_get_telemetry(const uint8_t *i, uint32_t n, dt_proto_telemetry *m) {
    uint32_t j, k;
    if (!size_ok(DT_PROTO_TELEMETRY, n)) return DT_PROTO_MALFORMED;
    m->first_tick = get_u64(i);
    m->count = get_u32(i + 8);
    m->reserved = get_u32(i + 12);
    if (m->count != (n - 16u) / DT_PROTO_SAMPLE_BYTES) return DT_PROTO_MALFORMED;
    for (j = 0; j < m->count; j++) {
        dt_proto_sample *s = &m->samples[j];
        const uint8_t *p = i + 16 + DT_PROTO_SAMPLE_BYTES * j;
        s->t = get_f64(p);
        for (k = 0; k < 3; k++) {
            s->expert[k] = get_f64(p + 8 + 8 * k);
            s->trainee[k] = get_f64(p + 32 + 8 * k);
            s->reference[k] = get_f64(p + 56 + 8 * k);
        }
        s->omega = get_f64(p + 80);
        s->flags = get_u32(p + 88);
        s->events = get_u32(p + 92);
    }
    return 0;
}

size_t dt_proto_put_decision(uint8_t *o, const dt_proto_decision *m) {
    put_u64(o, m->window);
    put_f64(o + 8, m->omega_target);
    put_f64(o + 16, m->proposed);
    put_f64(o + 24, m->skill);
    put_u64(o + 32, m->valid_until_tick);
    put_u32(o + 40, m->filter_flags);
    put_u32(o + 44, m->reserved);
    return 48;
}

int dt_proto_get_decision(const uint8_t *i, uint32_t n, dt_proto_decision *m) {
    if (n != 48) return DT_PROTO_MALFORMED;
    m->window = get_u64(i);
    m->omega_target = get_f64(i + 8);
    m->proposed = get_f64(i + 16);
    m->skill = get_f64(i + 24);
    m->valid_until_tick = get_u64(i + 32);
    m->filter_flags = get_u32(i + 40);
    m->reserved = get_u32(i + 44);
    return 0;
}

size_t dt_proto_put_ack(uint8_t *o, const dt_proto_ack *m) {
    put_u64(o, m->window);
    put_u64(o + 8, m->decision_seq);
    put_u32(o + 16, m->status);
    put_u32(o + 20, m->reserved);
    return 24;
}

int dt_proto_get_ack(const uint8_t *i, uint32_t n, dt_proto_ack *m) {
    if (n != 24) return DT_PROTO_MALFORMED;
    m->window = get_u64(i);
    m->decision_seq = get_u64(i + 8);
    m->status = get_u32(i + 16);
    m->reserved = get_u32(i + 20);
    return 0;
}

size_t dt_proto_put_bye(uint8_t *o, const dt_proto_bye *m) {
    put_u64(o, m->ticks);
    put_u64(o + 8, m->windows);
    put_f64(o + 16, m->mean_omega);
    put_u32(o + 24, m->stop_reason);
    put_u32(o + 28, m->violations);
    return 32;
}

int dt_proto_get_bye(const uint8_t *i, uint32_t n, dt_proto_bye *m) {
    if (n != 32) return DT_PROTO_MALFORMED;
    m->ticks = get_u64(i);
    m->windows = get_u64(i + 8);
    m->mean_omega = get_f64(i + 16);
    m->stop_reason = get_u32(i + 24);
    m->violations = get_u32(i + 28);
    return 0;
}

size_t dt_proto_put_refuse(uint8_t *o, const dt_proto_refuse *m) {
    size_t k;
    put_u32(o, m->code);
    put_u32(o + 4, m->reserved);
    for (k = 0; k < DT_PROTO_REASON_BYTES; k++) o[8 + k] = (uint8_t)m->reason[k];
    memcpy(o + 64, m->echo, DT_PROTO_NONCE_BYTES);
    return 96;
}

int dt_proto_get_refuse(const uint8_t *i, uint32_t n, dt_proto_refuse *m) {
    size_t k;
    if (n != 96) return DT_PROTO_MALFORMED;
    m->code = get_u32(i);
    m->reserved = get_u32(i + 4);
    for (k = 0; k < DT_PROTO_REASON_BYTES; k++) m->reason[k] = (char)i[8 + k];
    m->reason[DT_PROTO_REASON_BYTES - 1] = '\0'; /* always a string */
    memcpy(m->echo, i + 64, DT_PROTO_NONCE_BYTES);
    return 0;
}

size_t dt_proto_put_challenge(uint8_t *o, const dt_proto_challenge *m) {
    memcpy(o, m->echo, DT_PROTO_NONCE_BYTES);
    memcpy(o + 32, m->nonce, DT_PROTO_NONCE_BYTES);
    put_u64(o + 64, m->issued);
    memcpy(o + 72, m->cookie, DT_PROTO_COOKIE_BYTES);
    return DT_PROTO_CHALLENGE_BYTES;
}

int dt_proto_get_challenge(const uint8_t *i, uint32_t n, dt_proto_challenge *m) {
    if (n != DT_PROTO_CHALLENGE_BYTES) return DT_PROTO_MALFORMED;
    memcpy(m->echo, i, DT_PROTO_NONCE_BYTES);
    memcpy(m->nonce, i + 32, DT_PROTO_NONCE_BYTES);
    m->issued = get_u64(i + 64);
    memcpy(m->cookie, i + 72, DT_PROTO_COOKIE_BYTES);
    return 0;
}
