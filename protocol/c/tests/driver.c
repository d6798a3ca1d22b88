/*
 * Test driver for the C codec: reads one command per line on stdin, writes one answer per line
 * (a stream command writes one line per message, then "end ..."). Used by tests/embedded.
 *
 *   D <hex>                     decode            -> ok <fields> | err <rule>
 *   E <fields>                  encode            -> ok <hex>    | err <rule>
 *   EF <fields>                 encode and frame  -> ok <hex>    | err <rule>
 *   F <hex>                     frame bytes       -> ok <hex>
 *   S <chunk> <cap> <hex>       deframe a stream in chunks (0: byte by byte) into a cap-byte buffer
 *                               -> msg <fields> | bad <rule> ... then end dropped=.. frames=..
 *   H <8 hex float bits>        float -> half     -> ok <4 hex>
 *   HF <4 hex half bits>        half -> float     -> ok <8 hex>
 *   C <hex>                     count (builds with -DFERHAL_COUNT_STEPS): decode -> steps <rule> <n>
 *   X <hex>                     fuzz: decode, deframe, and re-encode what decodes -> ok|err <rule> <dropped>
 *
 * <fields>: space-separated key=value: kind seq stamp source(hex) category confidence(half hex)
 * votes(a,b,..) scores(half hex,..) valence arousal face frame raw width height encoding
 * data(hex) state detail(hex). Floats are given as binary32 bits (8 hex) when encoding.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ferhal_proto.h"

static char *line;
static size_t line_cap;

static int read_line(void)
{
    size_t n = 0;
    int c;
    while ((c = getchar()) != EOF && c != '\n') {
        if (n + 1 >= line_cap) {
            line_cap = line_cap ? line_cap * 2 : 4096;
            line = realloc(line, line_cap);
            if (!line)
                exit(3);
        }
        line[n++] = (char)c;
    }
    if (c == EOF && n == 0)
        return 0;
    if (!line) {
        line_cap = 16;
        line = malloc(line_cap);
        if (!line)
            exit(3);
    }
    line[n] = 0;
    return 1;
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

/* Decode hex s[0..n) into a fresh buffer (at least 1 byte so the pointer is never NULL). */
static uint8_t *unhex(const char *s, size_t n, size_t *len)
{
    uint8_t *b = malloc(n / 2 + 1);
    size_t i;
    if (!b)
        exit(3);
    for (i = 0; i + 1 < n; i += 2)
        b[i / 2] = (uint8_t)(hexval(s[i]) * 16 + hexval(s[i + 1]));
    *len = n / 2;
    return b;
}

static void put_hex(const uint8_t *b, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++)
        printf("%02x", b[i]);
}

static void print_fields(const ferhal_message *m)
{
    unsigned i;
    printf("kind=%u seq=%lu stamp=%llu source=", m->kind, (unsigned long)m->seq, (unsigned long long)m->stamp);
    put_hex((const uint8_t *)m->source, m->source_len);
    if (m->kind == FERHAL_KIND_EXPRESSION) {
        const ferhal_expression *e = &m->u.expr;
        printf(" category=%u", e->category);
        if (e->present & FERHAL_HAS_CONFIDENCE)
            printf(" confidence=%04x", ferhal_half_from_float(e->confidence));
        if (e->present & FERHAL_HAS_VOTES) {
            printf(" votes=");
            for (i = 0; i < 8; i++)
                printf(i ? ",%llu" : "%llu", (unsigned long long)e->votes[i]);
        }
        if (e->present & FERHAL_HAS_SCORES) {
            printf(" scores=");
            for (i = 0; i < 8; i++)
                printf(i ? ",%04x" : "%04x", ferhal_half_from_float(e->scores[i]));
        }
        if (e->present & FERHAL_HAS_VALENCE)
            printf(" valence=%04x", ferhal_half_from_float(e->valence));
        if (e->present & FERHAL_HAS_AROUSAL)
            printf(" arousal=%04x", ferhal_half_from_float(e->arousal));
        if (e->present & FERHAL_HAS_FACE) {
            printf(" face=");
            for (i = 0; i < 4; i++)
                printf(i ? ",%llu" : "%llu", (unsigned long long)e->face[i]);
        }
        if (e->present & FERHAL_HAS_FRAME)
            printf(" frame=%llu", (unsigned long long)e->frame);
        if (e->present & FERHAL_HAS_RAW)
            printf(" raw=%u", e->raw);
    } else if (m->kind == FERHAL_KIND_FRAME) {
        printf(" width=%u height=%u encoding=%u data=", m->u.frame.width, m->u.frame.height, m->u.frame.encoding);
        put_hex(m->u.frame.data, m->u.frame.data_len);
    } else {
        printf(" state=%u", m->u.status.state);
        if (m->u.status.has_detail) {
            printf(" detail=");
            put_hex((const uint8_t *)m->u.status.detail, m->u.status.detail_len);
        }
    }
}

static float float_of_bits(const char *s)
{
    uint32_t b = (uint32_t)strtoul(s, NULL, 16);
    float x;
    memcpy(&x, &b, 4);
    return x;
}

/* Parse "a,b,c" into n uint64 or float values. */
static void parse_list(const char *s, uint64_t *u, float *f, unsigned n)
{
    unsigned i;
    for (i = 0; i < n && *s; i++) {
        char *end;
        if (u)
            u[i] = strtoull(s, &end, 10);
        else {
            f[i] = float_of_bits(s);
            end = (char *)strchr(s, ',');
            if (!end)
                end = (char *)s + strlen(s);
        }
        s = *end == ',' ? end + 1 : end;
    }
}

/* Buffers that the parsed message points into; freed by the caller. */
static uint8_t *owned[3];

static void parse_fields(char *s, ferhal_message *m)
{
    char *tok;
    memset(m, 0, sizeof *m);
    for (tok = strtok(s, " "); tok; tok = strtok(NULL, " ")) {
        char *eq = strchr(tok, '=');
        const char *k = tok, *v;
        size_t n;
        if (!eq)
            continue;
        *eq = 0;
        v = eq + 1;
        if (!strcmp(k, "kind"))
            m->kind = (uint8_t)atoi(v);
        else if (!strcmp(k, "seq"))
            m->seq = (uint32_t)strtoul(v, NULL, 10);
        else if (!strcmp(k, "stamp"))
            m->stamp = strtoull(v, NULL, 10);
        else if (!strcmp(k, "source")) {
            owned[0] = unhex(v, strlen(v), &n);
            m->source = (const char *)owned[0];
            m->source_len = n;
        } else if (!strcmp(k, "category"))
            m->u.expr.category = (uint8_t)atoi(v);
        else if (!strcmp(k, "confidence")) {
            m->u.expr.confidence = float_of_bits(v);
            m->u.expr.present |= FERHAL_HAS_CONFIDENCE;
        } else if (!strcmp(k, "votes")) {
            parse_list(v, m->u.expr.votes, NULL, 8);
            m->u.expr.present |= FERHAL_HAS_VOTES;
        } else if (!strcmp(k, "scores")) {
            parse_list(v, NULL, m->u.expr.scores, 8);
            m->u.expr.present |= FERHAL_HAS_SCORES;
        } else if (!strcmp(k, "valence")) {
            m->u.expr.valence = float_of_bits(v);
            m->u.expr.present |= FERHAL_HAS_VALENCE;
        } else if (!strcmp(k, "arousal")) {
            m->u.expr.arousal = float_of_bits(v);
            m->u.expr.present |= FERHAL_HAS_AROUSAL;
        } else if (!strcmp(k, "face")) {
            parse_list(v, m->u.expr.face, NULL, 4);
            m->u.expr.present |= FERHAL_HAS_FACE;
        } else if (!strcmp(k, "frame")) {
            m->u.expr.frame = strtoull(v, NULL, 10);
            m->u.expr.present |= FERHAL_HAS_FRAME;
        } else if (!strcmp(k, "raw")) {
            m->u.expr.raw = (uint8_t)atoi(v);
            m->u.expr.present |= FERHAL_HAS_RAW;
        } else if (!strcmp(k, "width"))
            m->u.frame.width = (uint16_t)atoi(v);
        else if (!strcmp(k, "height"))
            m->u.frame.height = (uint16_t)atoi(v);
        else if (!strcmp(k, "encoding"))
            m->u.frame.encoding = (uint8_t)atoi(v);
        else if (!strcmp(k, "data")) {
            owned[1] = unhex(v, strlen(v), &n);
            m->u.frame.data = owned[1];
            m->u.frame.data_len = n;
        } else if (!strcmp(k, "state"))
            m->u.status.state = (uint8_t)atoi(v);
        else if (!strcmp(k, "detail")) {
            owned[2] = unhex(v, strlen(v), &n);
            m->u.status.has_detail = 1;
            m->u.status.detail = (const char *)owned[2];
            m->u.status.detail_len = n;
        }
    }
}

static void free_owned(void)
{
    unsigned i;
    for (i = 0; i < 3; i++) {
        free(owned[i]);
        owned[i] = NULL;
    }
}

static void cmd_encode(char *s, int framed)
{
    ferhal_message m;
    size_t need = 0, n = 0;
    uint8_t *out;
    int rc;
    parse_fields(s, &m);
    rc = ferhal_encode(&m, NULL, 0, &need);
    if (rc) {
        printf("err %s\n", ferhal_strerror(rc));
        free_owned();
        return;
    }
    if (framed)
        need = FERHAL_FRAME_BOUND(need);
    out = malloc(need + 1);
    if (!out)
        exit(3);
    /* first a buffer one byte short must be refused */
    if (need > 0) {
        rc = framed ? ferhal_encode_framed(&m, out, need - 1, &n) : ferhal_encode(&m, out, need - 1, &n);
        if (rc != FERHAL_E_BUFFER) {
            printf("err short-buffer-accepted\n");
            free(out);
            free_owned();
            return;
        }
    }
    rc = framed ? ferhal_encode_framed(&m, out, need, &n) : ferhal_encode(&m, out, need, &n);
    if (rc)
        printf("err %s\n", ferhal_strerror(rc));
    else {
        printf("ok ");
        put_hex(out, n);
        printf("\n");
    }
    free(out);
    free_owned();
}

static void cmd_stream(char *s)
{
    size_t chunk = strtoul(s, &s, 10), cap = strtoul(s, &s, 10), len, pos = 0;
    uint8_t *data, *buf;
    ferhal_deframer d;
    ferhal_message m;
    while (*s == ' ')
        s++;
    data = unhex(s, strlen(s), &len);
    buf = malloc(cap);
    if (!buf || ferhal_deframer_init(&d, buf, cap)) {
        printf("end init-failed\n");
        free(data);
        free(buf);
        return;
    }
    if (chunk == 0) {
        for (pos = 0; pos < len; pos++) {
            int rc = ferhal_deframer_push(&d, data[pos], &m);
            if (rc == 1) {
                printf("msg ");
                print_fields(&m);
                printf("\n");
            } else if (rc < 0)
                printf("bad %s\n", ferhal_strerror(rc));
        }
    } else {
        while (pos < len) {
            size_t n = len - pos < chunk ? len - pos : chunk, off = 0;
            while (off < n) {
                int got;
                off += ferhal_deframer_feed(&d, data + pos + off, n - off, &m, &got);
                if (got) {
                    printf("msg ");
                    print_fields(&m);
                    printf("\n");
                }
            }
            pos += n;
        }
    }
    printf("end dropped=%lu frames=%lu cobs=%lu crc=%lu short=%lu size=%lu decode=%lu\n",
           (unsigned long)d.dropped, (unsigned long)d.frames, (unsigned long)d.err_cobs,
           (unsigned long)d.err_crc, (unsigned long)d.err_short, (unsigned long)d.err_size,
           (unsigned long)d.err_decode);
    free(data);
    free(buf);
}

/* Fuzz one input: decode it exactly (a copy of just its bytes, so ASan sees any overread),
 * re-encode what decodes and require the same decode, and deframe it as a stream. */
static void cmd_fuzz(const char *s)
{
    size_t len, n = 0, i;
    uint8_t *data = unhex(s, strlen(s), &len), *exact, *enc, *buf;
    ferhal_message m, m2;
    ferhal_deframer d;
    int rc;
    exact = malloc(len ? len : 1);
    if (!exact)
        exit(3);
    memcpy(exact, data, len);
    rc = ferhal_decode(len ? exact : NULL, len, &m);
    if (rc == FERHAL_OK) {
        if (ferhal_encode(&m, NULL, 0, &n) != FERHAL_OK)
            abort();
        enc = malloc(n);
        if (!enc || ferhal_encode(&m, enc, n, &n) != FERHAL_OK || ferhal_decode(enc, n, &m2) != FERHAL_OK)
            abort();
        if (m2.kind != m.kind || m2.seq != m.seq || m2.stamp != m.stamp || m2.source_len != m.source_len)
            abort();
        free(enc);
    }
    buf = malloc(64);
    if (!buf || ferhal_deframer_init(&d, buf, 64))
        abort();
    for (i = 0; i < len; i++)
        (void)ferhal_deframer_push(&d, exact[i], &m2);
    printf("%s %s %lu\n", rc ? "err" : "ok", ferhal_strerror(rc), (unsigned long)d.dropped);
    free(buf);
    free(exact);
    free(data);
}

int main(void)
{
    while (read_line()) {
        char *s = line;
        if (!strncmp(s, "D ", 2) || !strcmp(s, "D")) {
            size_t len;
            uint8_t *b = unhex(s + (s[1] ? 2 : 1), strlen(s) - (s[1] ? 2 : 1), &len);
            ferhal_message m;
            int rc = ferhal_decode(len ? b : NULL, len, &m);
            if (rc)
                printf("err %s\n", ferhal_strerror(rc));
            else {
                printf("ok ");
                print_fields(&m);
                printf("\n");
            }
            free(b);
        } else if (!strncmp(s, "EF ", 3)) {
            cmd_encode(s + 3, 1);
        } else if (!strncmp(s, "E ", 2)) {
            cmd_encode(s + 2, 0);
        } else if (!strncmp(s, "F ", 2) || !strcmp(s, "F")) {
            size_t len, n = 0;
            uint8_t *b = unhex(s + (s[1] ? 2 : 1), strlen(s) - (s[1] ? 2 : 1), &len);
            uint8_t *out = malloc(FERHAL_FRAME_BOUND(len));
            if (!out || ferhal_frame_bytes(b, len, out, FERHAL_FRAME_BOUND(len), &n))
                printf("err frame\n");
            else {
                printf("ok ");
                put_hex(out, n);
                printf("\n");
            }
            free(out);
            free(b);
        } else if (!strncmp(s, "S ", 2)) {
            cmd_stream(s + 2);
        } else if (!strncmp(s, "HF ", 3)) {
            float x = ferhal_half_to_float((uint16_t)strtoul(s + 3, NULL, 16));
            uint32_t b;
            memcpy(&b, &x, 4);
            printf("ok %08lx\n", (unsigned long)b);
        } else if (!strncmp(s, "H ", 2)) {
            printf("ok %04x\n", ferhal_half_from_float(float_of_bits(s + 2)));
#ifdef FERHAL_COUNT_STEPS
        } else if (!strncmp(s, "C ", 2)) {
            size_t len;
            uint8_t *b = unhex(s + 2, strlen(s) - 2, &len);
            ferhal_message m;
            int rc;
            ferhal_steps = 0;
            rc = ferhal_decode(len ? b : NULL, len, &m);
            printf("steps %s %lu\n", ferhal_strerror(rc), ferhal_steps);
            free(b);
#endif
        } else if (!strncmp(s, "X ", 2) || !strcmp(s, "X")) {
            cmd_fuzz(s + (s[1] ? 2 : 1));
        } else {
            printf("err unknown-command\n");
        }
        fflush(stdout);
    }
    free(line);
    return 0;
}
