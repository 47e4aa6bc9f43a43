/* Unit tests of protocol v4 (dualtrain_proto.c): SHA-256 (FIPS 180-4 examples), HMAC-SHA256 (RFC 4231),
 * HKDF-SHA256 (RFC 5869), the shared datagram and handshake vectors (station/tests/proto_vectors.txt and
 * handshake_vectors.txt, also checked by the Python suite), the key file's grammar, and every way a datagram
 * must be dropped.  Prints "ok N checks" and exits 0, or the failures and 1.
 *
 *   gcc -std=c99 -O2 -Wall -Wextra -Werror -Istation/include station/src/dualtrain_proto.c \
 *       station/tests/test_proto.c -o test_proto && ./test_proto station/tests/proto_vectors.txt \
 *       station/tests/handshake_vectors.txt
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dualtrain_proto.h"

#include "check.h"

static size_t unhex(const char *s, uint8_t *out, size_t cap) {
    size_t n = 0;
    unsigned v;
    while (s[0] && s[1] && n < cap && sscanf(s, "%2x", &v) == 1) {
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

static int hex_is(const uint8_t *b, size_t n, const char *hex) {
    uint8_t want[64];
    return strlen(hex) == 2 * n && unhex(hex, want, sizeof want) == n && memcmp(b, want, n) == 0;
}

static void test_sha256(void) {
    static const char *a = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
    uint8_t d[32], *million = malloc(1000000);
    dt_sha256((const uint8_t *)"abc", 3, d);
    CHECK(hex_is(d, 32, "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"));
    dt_sha256((const uint8_t *)"", 0, d);
    CHECK(hex_is(d, 32, "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"));
    dt_sha256((const uint8_t *)a, strlen(a), d);
    CHECK(hex_is(d, 32, "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1"));
    CHECK(million != NULL);
    if (million) { /* one million 'a' */
        memset(million, 'a', 1000000);
        dt_sha256(million, 1000000, d);
        CHECK(hex_is(d, 32, "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"));
        free(million);
    }
}

static void test_hmac_rfc4231(void) {
    uint8_t key[131], data[160], d[32];
    const char *t6 = "Test Using Larger Than Block-Size Key - Hash Key First";
    const char *t7 = "This is a test using a larger than block-size key and a larger than block-size data. The key needs "
                     "to be hashed before being used by the HMAC algorithm.";
    int i;
    memset(key, 0x0b, 20); /* test case 1 */
    dt_hmac_sha256(key, 20, (const uint8_t *)"Hi There", 8, d);
    CHECK(hex_is(d, 32, "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"));
    dt_hmac_sha256((const uint8_t *)"Jefe", 4, (const uint8_t *)"what do ya want for nothing?", 28, d); /* 2 */
    CHECK(hex_is(d, 32, "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"));
    memset(key, 0xaa, 20); /* 3 */
    memset(data, 0xdd, 50);
    dt_hmac_sha256(key, 20, data, 50, d);
    CHECK(hex_is(d, 32, "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"));
    for (i = 0; i < 25; i++) key[i] = (uint8_t)(i + 1); /* 4 */
    memset(data, 0xcd, 50);
    dt_hmac_sha256(key, 25, data, 50, d);
    CHECK(hex_is(d, 32, "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"));
    memset(key, 0xaa, 131); /* 6 and 7: a key longer than the block */
    dt_hmac_sha256(key, 131, (const uint8_t *)t6, strlen(t6), d);
    CHECK(hex_is(d, 32, "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"));
    dt_hmac_sha256(key, 131, (const uint8_t *)t7, strlen(t7), d);
    CHECK(hex_is(d, 32, "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"));
}

static void test_hkdf_rfc5869(void) {
    uint8_t ikm[22], salt[13], info[10], prk[32], okm[42];
    int i;
    memset(ikm, 0x0b, sizeof ikm); /* test case 1 */
    for (i = 0; i < 13; i++) salt[i] = (uint8_t)i;
    for (i = 0; i < 10; i++) info[i] = (uint8_t)(0xf0 + i);
    dt_hkdf_extract(salt, 13, ikm, 22, prk);
    CHECK(hex_is(prk, 32, "077709362c2e32df0ddc3f0dc47bba6390b6c73bb50f9c3122ec844ad7c2b3e5"));
    CHECK(dt_hkdf_expand(prk, info, 10, okm, 42) == 0);
    CHECK(hex_is(okm, 42, "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865"));
    dt_hkdf_extract(NULL, 0, ikm, 22, prk); /* test case 3: no salt, no info */
    CHECK(hex_is(prk, 32, "19ef24a32c717b167f33a91d6f648bdf96596776afdb6377ac434c1c293ccb04"));
    CHECK(dt_hkdf_expand(prk, NULL, 0, okm, 42) == 0);
    CHECK(hex_is(okm, 42, "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8"));
    CHECK(dt_hkdf_expand(prk, info, 129, okm, 42) == -1 && dt_hkdf_expand(prk, info, 1, okm, 255 * 32 + 1) == -1);
    CHECK(dt_hkdf_expand(prk, info, 1, okm, 0) == -1); /* as the Python side: 1 to 255 * 32 bytes */
}

/* The key file's one grammar: 64 hex digits and at most a line end. */
static void test_parse_key(void) {
    static const char good[] = "000102030405060708090a0b0c0d0e0f101112131415161718191A1B1C1D1E1F";
    char text[80];
    uint8_t key[32];
    CHECK(dt_proto_parse_key(good, 64, key) && key[0] == 0 && key[31] == 0x1f);
    memcpy(text, good, 64), memcpy(text + 64, "\n", 1);
    CHECK(dt_proto_parse_key(text, 65, key));
    memcpy(text + 64, "\r\n", 2);
    CHECK(dt_proto_parse_key(text, 66, key));
    memcpy(text + 64, "\n\n", 2);
    CHECK(!dt_proto_parse_key(text, 66, key)); /* two line ends */
    memcpy(text + 64, " ", 1);
    CHECK(!dt_proto_parse_key(text, 65, key)); /* a trailing space */
    CHECK(!dt_proto_parse_key(good, 63, key) && !dt_proto_parse_key(good, 62, key));
    memcpy(text, good, 64);
    memcpy(text, "0x", 2);
    CHECK(!dt_proto_parse_key(text, 64, key)); /* sscanf's %x would have taken "0x" */
    memcpy(text, "-1", 2);
    CHECK(!dt_proto_parse_key(text, 64, key));
    memcpy(text, good, 64);
    text[10] = ' ';
    CHECK(!dt_proto_parse_key(text, 64, key));
}

/* The handshake's keys, as the Python side derived them (handshake_vectors.txt). */
static void test_handshake_vectors(const char *path) {
    static char line[4096];
    static uint8_t vals[8][256];
    static const char *names[7] = {"key", "hello_key", "challenge_key", "hello_payload", "challenge_payload", "up",
                                   "down"};
    size_t sizes[7] = {32, 32, 32, DT_PROTO_HELLO_BYTES, DT_PROTO_CHALLENGE_BYTES, 32, 32};
    uint8_t hk[32], ck[32], up[32], down[32];
    int found = 0, i;
    FILE *f = fopen(path, "r");
    CHECK(f != NULL);
    if (!f) return;
    while (fgets(line, sizeof line, f)) {
        char name[32], hex[1024];
        if (line[0] == '#' || sscanf(line, "%31s %1023s", name, hex) != 2) continue;
        for (i = 0; i < 7; i++)
            if (!strcmp(name, names[i])) {
                CHECK(unhex(hex, vals[i], sizeof vals[i]) == sizes[i]);
                found |= 1 << i;
            }
    }
    fclose(f);
    CHECK(found == 0x7f);
    dt_proto_handshake_keys(vals[0], hk, ck);
    CHECK(!memcmp(hk, vals[1], 32) && !memcmp(ck, vals[2], 32) && memcmp(hk, ck, 32));
    dt_proto_session_keys(vals[0], vals[3], vals[4], up, down);
    CHECK(!memcmp(up, vals[5], 32) && !memcmp(down, vals[6], 32) && memcmp(up, down, 32));
    vals[4][40] ^= 1u; /* another server nonce: other keys */
    dt_proto_session_keys(vals[0], vals[3], vals[4], up, down);
    CHECK(memcmp(up, vals[5], 32) && memcmp(down, vals[6], 32));
}

/* Every corruption of an authentic datagram is dropped, with the right reason; the replay window holds. */
static void test_drops(const uint8_t *dg, size_t n, const uint8_t key[32], uint64_t session, int kind) {
    uint8_t buf[DT_PROTO_MAX_DATAGRAM], other[32];
    dt_proto_replay r;
    dt_proto_header h;
    const uint8_t *p;
    size_t i;
    unsigned all = 0x3feu; /* kinds 1..9 */
    memset(&r, 0, sizeof r);
    for (i = 0; i < n; i++) { /* one flipped bit anywhere: never opened */
        int v;
        memcpy(buf, dg, n);
        buf[i] ^= (uint8_t)(1u << (i % 8));
        v = dt_proto_open(buf, n, key, session, all, &r, &h, &p);
        CHECK(v != DT_PROTO_OK);
        if (i >= 8 && i < 24) CHECK(v == DT_PROTO_FORGED); /* session and seq are covered by the tag */
    }
    CHECK(r.highest == 0 && r.seen == 0); /* nothing forged moved the window */
    CHECK(dt_proto_open(dg, n - 1, key, session, all, &r, &h, &p) == DT_PROTO_TRUNCATED);
    CHECK(dt_proto_open(dg, 40, key, session, all, &r, &h, &p) == DT_PROTO_TRUNCATED);
    memcpy(other, key, 32);
    other[31] ^= 1u;
    CHECK(dt_proto_open(dg, n, other, session, all, &r, &h, &p) == DT_PROTO_FORGED); /* the right format, wrong key */
    CHECK(dt_proto_open(dg, n, key, session ^ 1u, all, &r, &h, &p) == DT_PROTO_WRONG_SESSION);
    CHECK(dt_proto_open(dg, n, key, session, all & ~(1u << kind), &r, &h, &p) == DT_PROTO_UNEXPECTED);
    CHECK(dt_proto_open(dg, n, key, session, all, &r, &h, &p) == DT_PROTO_OK);
    CHECK(dt_proto_open(dg, n, key, session, all, &r, &h, &p) == DT_PROTO_REPLAYED); /* the same datagram again */
}

/* A fuzzer over one authentic datagram: random bytes changed, cut or added (a fixed LCG: the same cases every
 * run), each opened under every kind and, when the header is right, decoded by every payload reader.  Nothing may
 * be opened that was changed, and (under the sanitizers) nothing may read or write out of bounds. */
static unsigned long fuzz_state = 12345u;
static unsigned fuzz_next(void) {
    fuzz_state = fuzz_state * 6364136223846793005ul + 1442695040888963407ul;
    return (unsigned)(fuzz_state >> 33);
}

static void fuzz(const uint8_t *dg, size_t n, const uint8_t key[32], uint64_t session) {
    uint8_t buf[DT_PROTO_MAX_DATAGRAM + 64];
    int round;
    for (round = 0; round < 2000; round++) {
        size_t len = n, k, changes = 1 + fuzz_next() % 4;
        dt_proto_replay r = {0, 0};
        dt_proto_header h;
        const uint8_t *p = NULL;
        int v, changed;
        memcpy(buf, dg, n);
        for (k = 0; k < changes; k++) {
            unsigned what = fuzz_next() % 3, at = fuzz_next() % (unsigned)len;
            if (what == 0) buf[at] = (uint8_t)fuzz_next();
            else if (what == 1 && len > 1) len = at ? at : 1; /* cut */
            else if (len < sizeof buf) buf[len++] = (uint8_t)fuzz_next(); /* grown by a byte */
        }
        v = dt_proto_open(buf, len, key, session, 0x3feu, &r, &h, &p);
        changed = len != n || memcmp(buf, dg, n) != 0; /* (a cut grown back to the same bytes is no change) */
        if (changed) CHECK(v != DT_PROTO_OK);
        if (len >= DT_PROTO_HEADER_BYTES) { /* every decoder on whatever follows the header, at every size */
            uint32_t m = (uint32_t)(len - DT_PROTO_HEADER_BYTES);
            dt_proto_hello a;
            dt_proto_telemetry b;
            dt_proto_decision c;
            dt_proto_ack d;
            dt_proto_bye e;
            dt_proto_refuse f;
            dt_proto_challenge g;
            const uint8_t *q = buf + DT_PROTO_HEADER_BYTES;
            int bad = dt_proto_get_hello(q, m, &a) | dt_proto_get_telemetry(q, m, &b) | dt_proto_get_decision(q, m, &c) |
                      dt_proto_get_ack(q, m, &d) | dt_proto_get_bye(q, m, &e) | dt_proto_get_refuse(q, m, &f) |
                      dt_proto_get_challenge(q, m, &g);
            (void)bad;
        }
    }
}

static void test_vectors(const char *path) {
    FILE *f = fopen(path, "r");
    static char line[16384], payload_hex[8192], dg_hex[8192];
    int lines = 0;
    CHECK(f != NULL);
    if (!f) return;
    while (fgets(line, sizeof line, f)) {
        int kind;
        unsigned long long session, seq;
        char key_hex[80];
        uint8_t key[32], payload[DT_PROTO_MAX_DATAGRAM], want[DT_PROTO_MAX_DATAGRAM], got[DT_PROTO_MAX_DATAGRAM];
        uint8_t again[DT_PROTO_MAX_DATAGRAM];
        size_t np, nd, n, m = 0;
        dt_proto_replay r;
        dt_proto_header h;
        const uint8_t *p = NULL;
        if (line[0] == '#' || line[0] == '\n') continue;
        if (sscanf(line, "%d %llx %llu %79s %8191s %8191s", &kind, &session, &seq, key_hex, payload_hex, dg_hex) != 6) {
            CHECK(0 && "a vector line could not be read");
            continue;
        }
        lines++;
        CHECK(unhex(key_hex, key, 32) == 32);
        np = unhex(payload_hex, payload, sizeof payload);
        nd = unhex(dg_hex, want, sizeof want);
        n = dt_proto_seal(got, sizeof got, kind, session, seq, payload, (uint32_t)np, key);
        CHECK(n == nd && memcmp(got, want, nd) == 0); /* sealed byte for byte as the Python side did */
        memset(&r, 0, sizeof r);
        CHECK(dt_proto_open(want, nd, key, session, 1u << kind, &r, &h, &p) == DT_PROTO_OK);
        CHECK(h.kind == kind && h.session == session && h.seq == seq && h.payload_bytes == np);
        /* the payload decodes and encodes back to the same bytes */
        switch (kind) {
        case DT_PROTO_HELLO: {
            dt_proto_hello x;
            CHECK(dt_proto_get_hello(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_hello(again, &x);
            CHECK(x.window_samples > 0 && x.dt > 0.0);
            break;
        }
        case DT_PROTO_TELEMETRY: {
            dt_proto_telemetry x;
            CHECK(dt_proto_get_telemetry(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_telemetry(again, &x);
            CHECK(x.count >= 1 && x.count <= DT_PROTO_MAX_BATCH);
            break;
        }
        case DT_PROTO_DECISION: {
            dt_proto_decision x;
            CHECK(dt_proto_get_decision(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_decision(again, &x);
            CHECK(x.omega_target >= 0.0 && x.omega_target <= 1.0);
            break;
        }
        case DT_PROTO_ACK: {
            dt_proto_ack x;
            CHECK(dt_proto_get_ack(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_ack(again, &x);
            break;
        }
        case DT_PROTO_BYE: {
            dt_proto_bye x;
            CHECK(dt_proto_get_bye(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_bye(again, &x);
            break;
        }
        case DT_PROTO_REFUSE: {
            dt_proto_refuse x;
            CHECK(dt_proto_get_refuse(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_refuse(again, &x);
            CHECK((x.code == 1 || x.code == 2) && strlen(x.reason) < DT_PROTO_REASON_BYTES);
            break;
        }
        case DT_PROTO_CHALLENGE: {
            dt_proto_challenge x;
            CHECK(dt_proto_get_challenge(p, (uint32_t)np, &x) == 0);
            m = dt_proto_put_challenge(again, &x);
            CHECK(x.issued == 123456789u && x.echo[0] == 100 && x.nonce[0] == 200);
            break;
        }
        case DT_PROTO_ACCEPT: /* the server's nonce: nothing to decode */
            memcpy(again, p, np);
            m = np;
            CHECK(np == DT_PROTO_NONCE_BYTES);
            break;
        case DT_PROTO_ANSWER: /* two payloads as sent: nothing to decode */
            memcpy(again, p, np);
            m = np;
            CHECK(np == DT_PROTO_HELLO_BYTES + DT_PROTO_CHALLENGE_BYTES);
            break;
        default: CHECK(0 && "unknown kind in the vectors");
        }
        CHECK(m == np && memcmp(again, payload, np) == 0);
        test_drops(want, nd, key, session, kind);
        fuzz(want, nd, key, session);
    }
    fclose(f);
    CHECK(lines >= 14); /* every vector of the file was compared */
}

/* The replay window: fresh numbers in any order within 64 are taken once; older ones and 0 never. */
static void test_replay_window(void) {
    uint8_t key[32], buf[DT_PROTO_MAX_DATAGRAM], payload[24];
    dt_proto_ack a = {1, 1, 0, 0};
    dt_proto_replay r;
    dt_proto_header h;
    const uint8_t *p;
    uint64_t order[6] = {100, 37, 99, 163, 100, 36}, k;
    int expect[6] = {DT_PROTO_OK, DT_PROTO_OK, DT_PROTO_OK, DT_PROTO_OK, DT_PROTO_REPLAYED, DT_PROTO_REPLAYED};
    int i;
    size_t n;
    memset(key, 7, sizeof key);
    memset(&r, 0, sizeof r);
    dt_proto_put_ack(payload, &a);
    for (i = 0; i < 6; i++) {
        n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, order[i], payload, 24, key);
        CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == expect[i]);
    }
    /* 37 was taken before 163 moved the window on; 99 is 64 behind 163: too old now */
    n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, 99, payload, 24, key);
    CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_REPLAYED);
    n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, 0, payload, 24, key);
    CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_REPLAYED);
    for (k = 164; k < 400; k++) { /* a steady stream is always taken */
        n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, k, payload, 24, key);
        CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_OK);
    }
    CHECK(dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, 5, payload, 23, key) == 0); /* wrong payload size */
    CHECK(dt_proto_seal(buf, 50, DT_PROTO_ACK, 42, 5, payload, 24, key) == 0);         /* does not fit */
    CHECK(dt_proto_payload_bytes(DT_PROTO_TELEMETRY, 11) == 0 && dt_proto_payload_bytes(10, 1) == 0);
    /* an authentic number far ahead (a bug, or 2^64 - 1) is refused and leaves the window where it was */
    n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, 399 + DT_PROTO_SEQ_JUMP + 1, payload, 24, key);
    CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_REPLAYED && r.highest == 399);
    n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, ~(uint64_t)0, payload, 24, key);
    CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_REPLAYED && r.highest == 399);
    n = dt_proto_seal(buf, sizeof buf, DT_PROTO_ACK, 42, 399 + DT_PROTO_SEQ_JUMP, payload, 24, key);
    CHECK(dt_proto_open(buf, n, key, 42, 1u << DT_PROTO_ACK, &r, &h, &p) == DT_PROTO_OK);
}

int main(int argc, char **argv) {
    test_sha256();
    test_hmac_rfc4231();
    test_hkdf_rfc5869();
    test_parse_key();
    test_replay_window();
    test_vectors(argc > 1 ? argv[1] : "station/tests/proto_vectors.txt");
    test_handshake_vectors(argc > 2 ? argv[2] : "station/tests/handshake_vectors.txt");
    if (failures) {
        fprintf(stderr, "%d of %d checks failed\n", failures, checks);
        return 1;
    }
    printf("ok %d checks\n", checks);
    return 0;
}
