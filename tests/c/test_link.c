/*
 * Unit tests of the link protocol (csrc/osp_link.c): the CRC and the worked example of
 * docs/link.md, round trips, resynchronisation, 10^6 frames with random bit flips (none
 * accepted), and a fuzz of 10^7 random and mutated bytes (nothing accepted that was not sent).
 * Prints "N checks, 0 failures"; exit status 1 on any failure.
 */
#include "osp_link.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int failures = 0;
static long checks = 0;

#define CHECK(cond)                                                                        \
    do {                                                                                   \
        checks++;                                                                          \
        if (!(cond)) {                                                                     \
            failures++;                                                                    \
            if (failures < 50) fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                                  \
    } while (0)

static unsigned long long rng = 0x9E3779B97F4A7C15ULL;
static uint32_t rnd(void)
{
    rng ^= rng >> 12;
    rng ^= rng << 25;
    rng ^= rng >> 27;
    return (uint32_t)((rng * 2685821657736338717ULL) >> 32);
}

static void random_data(osp_link_data *f, int n, uint32_t seq)
{
    int i;
    memset(f, 0, sizeof *f);
    f->n_sensors = (uint8_t)n;
    f->seq = seq;
    f->t_us = rnd();
    for (i = 0; i < n; i++) {
        /* Small totals (many zero bytes, the COBS work) and large ones alike. */
        uint32_t r = rnd();
        f->s[i].dx_total = (r & 1u) ? rnd() : (rnd() & 0xFFu);
        f->s[i].dy_total = (r & 2u) ? rnd() : 0u;
        f->s[i].squal = (uint8_t)(rnd() & 0xFFu);
        f->s[i].status = (uint8_t)(rnd() & 0x1Fu);
    }
}

static int same_data(const osp_link_data *a, const osp_link_data *b)
{
    int i;
    if (a->n_sensors != b->n_sensors || a->seq != b->seq || a->t_us != b->t_us) return 0;
    for (i = 0; i < a->n_sensors; i++) {
        if (a->s[i].dx_total != b->s[i].dx_total || a->s[i].dy_total != b->s[i].dy_total ||
            a->s[i].squal != b->s[i].squal || a->s[i].status != b->s[i].status)
            return 0;
    }
    return 1;
}

/* Feed a whole buffer; collect data frames into out (up to cap); returns how many. */
static size_t feed(osp_link_decoder *d, const uint8_t *p, size_t n, osp_link_data *out, size_t cap, size_t *headers)
{
    size_t got = 0;
    while (n > 0) {
        int ev;
        size_t k = osp_link_decode(d, p, n, &ev);
        CHECK(k >= 1 && k <= n);
        CHECK(d->len < sizeof d->buf);
        p += k;
        n -= k;
        if (ev == OSP_LINK_DATA && got < cap) out[got++] = d->data;
        if (ev == OSP_LINK_HEADER && headers) (*headers)++;
    }
    return got;
}

static void test_crc_and_example(void)
{
    static const char *names[] = {"s1", "s2"};
    static const uint8_t want_data[] = {
#include "link_example.inc"
    };
    osp_link_data f;
    osp_link_decoder d;
    uint8_t out[OSP_LINK_MAX_FRAME];
    size_t n;
    int ev = 0;
    CHECK(osp_link_crc32c(0, (const uint8_t *)"123456789", 9) == 0xE3069283u);
    /* CRC continues: two halves give the CRC of the whole. */
    CHECK(osp_link_crc32c(osp_link_crc32c(0, (const uint8_t *)"1234", 4), (const uint8_t *)"56789", 5) == 0xE3069283u);
    CHECK(osp_link_layout_id(names, 2) == osp_link_crc32c(0, (const uint8_t *)"s1\ns2\n", 6));
    /* The worked example of docs/link.md: seq 7, t 20000 us, s1 totals (+5, -3), squal 100,
     * valid; s2 no reading (lifted), totals (256, 0). */
    memset(&f, 0, sizeof f);
    f.n_sensors = 2;
    f.seq = 7;
    f.t_us = 20000;
    f.s[0].dx_total = 5;
    f.s[0].dy_total = (uint32_t)-3;
    f.s[0].squal = 100;
    f.s[0].status = OSP_LINK_ST_VALID | OSP_LINK_ST_SQUAL;
    f.s[1].dx_total = 256;
    f.s[1].dy_total = 0;
    f.s[1].squal = 0;
    f.s[1].status = OSP_LINK_ST_LIFT;
    n = osp_link_encode_data(&f, out, sizeof out);
    CHECK(n == sizeof want_data);
    CHECK(n == sizeof want_data && memcmp(out, want_data, n) == 0);
    if (n != sizeof want_data || memcmp(out, want_data, n) != 0) {
        size_t i;
        for (i = 0; i < n; i++) printf("0x%02X,%s", out[i], (i % 12 == 11) ? "\n" : " ");
        printf("\n");
    }
    osp_link_decoder_init(&d);
    CHECK(osp_link_decode(&d, want_data, sizeof want_data, &ev) == sizeof want_data);
    CHECK(ev == OSP_LINK_DATA && same_data(&d.data, &f));
    CHECK(d.data.s[0].dy_total == 0xFFFFFFFDu);
    /* Too small an output buffer: nothing written, 0 returned. */
    CHECK(osp_link_encode_data(&f, out, sizeof want_data - 1) == 0);
    f.n_sensors = 0;
    CHECK(osp_link_encode_data(&f, out, sizeof out) == 0);
}

static void test_round_trips(void)
{
    int n, k, ev;
    uint8_t buf[OSP_LINK_MAX_FRAME];
    osp_link_decoder d;
    osp_link_header h, h2;
    osp_link_decoder_init(&d);
    for (n = 1; n <= OSP_LINK_MAX_SENSORS; n++) {
        for (k = 0; k < 200; k++) {
            osp_link_data f;
            size_t len, i;
            random_data(&f, n, rnd());
            if (k == 0) { /* long runs without zero: COBS blocks of 254 */
                for (i = 0; i < (size_t)n; i++) {
                    f.s[i].dx_total = f.s[i].dy_total = 0xFFFFFFFFu;
                    f.s[i].squal = f.s[i].status = 0xFF;
                }
            }
            len = osp_link_encode_data(&f, buf, sizeof buf);
            CHECK(len > 0 && len <= OSP_LINK_MAX_FRAME);
            CHECK(buf[len - 1] == 0);
            for (i = 0; i + 1 < len; i++) CHECK(buf[i] != 0);
            /* Byte at a time. */
            ev = OSP_LINK_NONE;
            for (i = 0; i < len; i++) {
                int e = osp_link_decode_byte(&d, buf[i]);
                CHECK(i + 1 == len || e == OSP_LINK_NONE);
                ev = e;
            }
            CHECK(ev == OSP_LINK_DATA && same_data(&d.data, &f));
        }
    }
    memset(&h, 0, sizeof h);
    h.version = OSP_LINK_VERSION;
    h.n_sensors = 8;
    h.flags = OSP_LINK_HF_SQUAL;
    h.rate_mhz = 8000000u;
    h.layout_id = 0xDEADBEEFu;
    h.boot_id = 0x01020304u;
    h.next_seq = 0;
    {
        size_t len = osp_link_encode_header(&h, buf, sizeof buf);
        size_t used = osp_link_decode(&d, buf, len, &ev);
        CHECK(used == len && ev == OSP_LINK_HEADER);
        h2 = d.header;
        CHECK(h2.version == 1 && h2.n_sensors == 8 && h2.flags == 1 && h2.rate_mhz == 8000000u &&
              h2.layout_id == 0xDEADBEEFu && h2.boot_id == 0x01020304u && h2.next_seq == 0);
        /* Another version: recognised as such, not accepted. */
        h.version = 2;
        len = osp_link_encode_header(&h, buf, sizeof buf);
        osp_link_decode(&d, buf, len, &ev);
        CHECK(ev == OSP_LINK_ERR_VERSION && d.version == 2 && d.stats.version_errors == 1);
        h.n_sensors = 0;
        CHECK(osp_link_encode_header(&h, buf, sizeof buf) == 0);
    }
}

static void test_resync(void)
{
    uint8_t stream[4096];
    size_t n = 0, len, got, i;
    osp_link_data f[3], out[8];
    osp_link_decoder d;
    uint8_t buf[OSP_LINK_MAX_FRAME];
    for (i = 0; i < 3; i++) random_data(&f[i], 8, (uint32_t)i);
    /* garbage, a frame cut short, a whole frame, a frame whose delimiter is lost (merges into
     * the next, both lost), then a whole frame. */
    for (i = 0; i < 37; i++) stream[n++] = (uint8_t)(rnd() | 1u);
    stream[n++] = 0;
    len = osp_link_encode_data(&f[0], buf, sizeof buf);
    memcpy(stream + n, buf, len / 2);
    n += len / 2;
    stream[n++] = 0;
    memcpy(stream + n, buf, len);
    n += len;
    len = osp_link_encode_data(&f[1], buf, sizeof buf);
    memcpy(stream + n, buf, len - 1); /* no delimiter */
    n += len - 1;
    len = osp_link_encode_data(&f[2], buf, sizeof buf);
    memcpy(stream + n, buf, len);
    n += len;
    len = osp_link_encode_data(&f[2], buf, sizeof buf);
    memcpy(stream + n, buf, len);
    n += len;
    osp_link_decoder_init(&d);
    got = feed(&d, stream, n, out, 8, NULL);
    CHECK(got == 2 && same_data(&out[0], &f[0]) && same_data(&out[1], &f[2]));
    CHECK(d.stats.resyncs == 3 && d.stats.data == 2 && d.stats.bytes == (uint32_t)n);
    CHECK(d.stats.crc_errors + d.stats.cobs_errors + d.stats.format_errors == 3);
    /* Overlong: 5000 non-zero bytes, then a frame. */
    osp_link_decoder_init(&d);
    for (i = 0; i < 5000; i++) {
        int e = osp_link_decode_byte(&d, (uint8_t)(1 + i % 255));
        CHECK(e == OSP_LINK_NONE);
    }
    len = osp_link_encode_data(&f[1], buf, sizeof buf);
    got = feed(&d, buf, len, out, 8, NULL);
    CHECK(got == 0 && d.stats.overflows == 1); /* the frame's bytes joined the overlong stretch */
    got = feed(&d, buf, len, out, 8, NULL);
    CHECK(got == 1 && same_data(&out[0], &f[1]));
}

/* 10^6 frames, half of them with 1 to 8 random bit flips anywhere (delimiters included): not one
 * flipped frame is accepted, and no intact frame is accepted other than as sent. */
static void test_bit_flips(void)
{
    enum { FRAMES = 1000000, BATCH = 1000 };
    static uint8_t stream[BATCH * OSP_LINK_MAX_FRAME];
    static osp_link_data sent[BATCH];
    static int flipped[BATCH];
    osp_link_decoder d;
    long accepted = 0, accepted_flipped = 0, intact = 0, mismatched = 0;
    int b;
    osp_link_decoder_init(&d);
    for (b = 0; b < FRAMES / BATCH; b++) {
        size_t n = 0;
        int k;
        uint32_t seq0 = (uint32_t)b * BATCH;
        for (k = 0; k < BATCH; k++) {
            size_t len;
            random_data(&sent[k], 1 + (int)(rnd() % 8u), seq0 + (uint32_t)k);
            len = osp_link_encode_data(&sent[k], stream + n, sizeof stream - n);
            flipped[k] = (rnd() & 1u) ? 0 : 1 + (int)(rnd() % 8u);
            if (flipped[k]) {
                int j;
                for (j = 0; j < flipped[k]; j++) {
                    uint32_t at = rnd() % (uint32_t)len;
                    stream[n + at] ^= (uint8_t)(1u << (rnd() % 8u));
                }
            } else {
                intact++;
            }
            n += len;
        }
        {
            const uint8_t *p = stream;
            size_t left = n;
            while (left > 0) {
                int ev;
                size_t used = osp_link_decode(&d, p, left, &ev);
                p += used;
                left -= used;
                if (ev == OSP_LINK_DATA) {
                    uint32_t i = d.data.seq - seq0;
                    accepted++;
                    if (i >= BATCH || !same_data(&d.data, &sent[i])) mismatched++;
                    else if (flipped[i]) accepted_flipped++;
                }
            }
        }
    }
    /* An even number of flips of one bit cancels: such a frame is intact again, and equal to
     * what was sent, which same_data() checks; so count only content differences as accepting
     * corruption. */
    CHECK(mismatched == 0);
    /* Most intact frames get through (a flip in a neighbour's delimiter costs both). */
    CHECK(accepted - accepted_flipped >= intact * 8 / 10);
    printf("bit flips: %d frames, %ld intact, %ld accepted, %ld accepted with content as sent after flips "
           "that cancelled, %ld corrupted accepted\n", FRAMES, intact, accepted, accepted_flipped, mismatched);
}

/* Random bytes and mutated valid streams, 10^7 bytes in all: the decoder never touches memory
 * outside its struct (ASan), never misbehaves arithmetically (UBSan), always makes progress,
 * and accepts only frames that were sent. */
static void test_fuzz(void)
{
    enum { CHUNK = 65536 };
    static uint8_t s[CHUNK + 4096];
    static osp_link_data sent[2048];
    osp_link_decoder d;
    long total = 0, accepted_random = 0, bad_mutated = 0, accepted_mutated = 0;
    int round;
    osp_link_decoder_init(&d);
    for (round = 0; total < 10000000L; round++) {
        size_t n = 0, i;
        int nsent = 0;
        if (round % 2 == 0) {
            /* Random bytes, biased towards zeros and small values so that short stretches occur. */
            for (i = 0; i < CHUNK; i++) {
                uint32_t r = rnd();
                s[i] = (uint8_t)((r & 7u) == 0 ? 0u : ((r >> 3) & 1u) ? (r >> 8) & 0xFFu : (r >> 8) & 3u);
            }
            n = CHUNK;
        } else {
            /* Valid frames, then mutations: byte changes, zeroed bytes, deletions, duplications. */
            while (n < CHUNK - OSP_LINK_MAX_FRAME && nsent < 2048) {
                random_data(&sent[nsent], 1 + (int)(rnd() % 32u), (uint32_t)nsent);
                n += osp_link_encode_data(&sent[nsent], s + n, sizeof s - n);
                nsent++;
            }
            for (i = 0; i < 200; i++) {
                uint32_t at = rnd() % (uint32_t)n, op = rnd() % 4u;
                if (op == 0) s[at] = (uint8_t)rnd();
                else if (op == 1) s[at] = 0;
                else if (op == 2 && n > 2) {
                    memmove(s + at, s + at + 1, n - at - 1);
                    n--;
                } else if (n + 64 < sizeof s) {
                    uint32_t len = 1 + rnd() % 64u;
                    if (at + len > n) len = (uint32_t)(n - at);
                    memmove(s + at + len, s + at, n - at);
                    n += len;
                }
            }
        }
        {
            const uint8_t *p = s;
            size_t left = n;
            while (left > 0) {
                int ev;
                size_t used = osp_link_decode(&d, p, left, &ev);
                CHECK(used >= 1);
                p += used;
                left -= used;
                if (ev == OSP_LINK_DATA || ev == OSP_LINK_HEADER) {
                    if (round % 2 == 0) accepted_random++;
                    else if (ev == OSP_LINK_HEADER || d.data.seq >= (uint32_t)nsent || !same_data(&d.data, &sent[d.data.seq]))
                        bad_mutated++;
                    else
                        accepted_mutated++;
                }
            }
        }
        total += (long)n;
        /* Restarting mid-stream is allowed at any point. */
        if (round % 17 == 16) osp_link_decoder_init(&d);
    }
    CHECK(accepted_random == 0);
    CHECK(bad_mutated == 0);
    CHECK(accepted_mutated > 1000);
    printf("fuzz: %ld bytes, %ld frames accepted from random bytes, %ld from mutated streams (all as sent), "
           "%ld not as sent\n", total, accepted_random, accepted_mutated, bad_mutated);
}

int main(void)
{
    test_crc_and_example();
    test_round_trips();
    test_resync();
    test_bit_flips();
    test_fuzz();
    printf("%ld checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
