/* The LED board's logic (see board.h): apply expressions, count bad frames, write statuses. */
#include "board.h"

#include <string.h>

/* firmware_mocks/led_board.toml: categories in docs/PROTOCOL.md order, then "off". */
static const char *const NAMES[9] = {"neutral", "happy", "sad", "surprise", "fear", "disgust", "anger", "contempt",
                                     "off"};
static const uint8_t COLOURS[9][3] = {
    {0xff, 0xff, 0xff}, {0xff, 0xd7, 0x00}, {0x1e, 0x90, 0xff}, {0xff, 0x8c, 0x00}, {0x8a, 0x2b, 0xe2},
    {0x32, 0xcd, 0x32}, {0xff, 0x00, 0x00}, {0x8b, 0x45, 0x13}, {0x00, 0x00, 0x00},
};

const char *board_category_name(int c)
{
    return NAMES[(c < 0 || c > 7) ? 8 : c];
}

void board_init(led_board *b, const char *name)
{
    memset(b, 0, sizeof *b);
    b->name = name;
    b->name_len = strlen(name);
    b->category = -1;
    b->state = FERHAL_STATE_ONLINE;
    (void)ferhal_deframer_init(&b->rx, b->rx_buf, sizeof b->rx_buf);
}

int board_push(led_board *b, uint8_t byte)
{
    ferhal_message *mp = &b->msg;
    int rc = ferhal_deframer_push(&b->rx, byte, mp);
    if (rc < 0) { /* dropped and counted by the deframer: report the first of a run */
        if (b->state == FERHAL_STATE_FAULT)
            return 0;
        b->state = FERHAL_STATE_FAULT;
        return 1;
    }
    if (rc == 0 || mp->kind != FERHAL_KIND_EXPRESSION)
        return 0; /* frames and statuses are not for a LED board */
    b->shown++;
    if ((int)mp->u.expr.category == b->category && b->state == FERHAL_STATE_ONLINE)
        return 0;
    b->category = mp->u.expr.category;
    memcpy(b->led, COLOURS[b->category], 3);
    b->state = FERHAL_STATE_ONLINE;
    return 1;
}

/* ---- a detail string without printf */

typedef struct {
    char *p;
    size_t n, cap;
} text;

static void put_s(text *t, const char *s)
{
    while (*s && t->n < t->cap)
        t->p[t->n++] = *s++;
}

static void put_u(text *t, uint32_t v)
{
    char digits[10];
    int i = 0;
    do {
        digits[i++] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    while (i-- > 0 && t->n < t->cap)
        t->p[t->n++] = digits[i];
}

static void put_colour(text *t, const uint8_t rgb[3])
{
    static const char HEX[] = "0123456789abcdef";
    int i;
    put_s(t, "#");
    for (i = 0; i < 3 && t->n + 2u <= t->cap; i++) {
        t->p[t->n++] = HEX[rgb[i] >> 4];
        t->p[t->n++] = HEX[rgb[i] & 15u];
    }
}

size_t board_status(led_board *b, uint64_t stamp_us, uint8_t *out, size_t cap)
{
    char *detail = b->detail;
    text t = {detail, 0, sizeof b->detail};
    const ferhal_deframer *d = &b->rx;
    ferhal_message *mp = &b->msg;
    size_t n = 0;

    /* the mock's words first ("showing happy #ffd700; shown 3; bad frames 0"), then the counters */
    put_s(&t, "showing ");
    put_s(&t, board_category_name(b->category));
    put_s(&t, " ");
    put_colour(&t, b->category < 0 ? COLOURS[8] : COLOURS[b->category]);
    put_s(&t, "; shown ");
    put_u(&t, b->shown);
    put_s(&t, "; bad frames ");
    put_u(&t, d->dropped);
    if (d->dropped) {
        put_s(&t, "; cobs ");
        put_u(&t, d->err_cobs);
        put_s(&t, " crc ");
        put_u(&t, d->err_crc);
        put_s(&t, " short ");
        put_u(&t, d->err_short);
        put_s(&t, " size ");
        put_u(&t, d->err_size);
        put_s(&t, " decode ");
        put_u(&t, d->err_decode);
        put_s(&t, "; last ");
        put_s(&t, ferhal_strerror(d->last_error));
    }
    if (b->lost) {
        put_s(&t, "; lost bytes ");
        put_u(&t, b->lost);
    }
    put_s(&t, "; frames ");
    put_u(&t, d->frames);

    ferhal_message_init(mp, FERHAL_KIND_STATUS);
    mp->seq = b->seq;
    mp->stamp = stamp_us;
    mp->source = b->name;
    mp->source_len = b->name_len;
    mp->u.status.state = b->state;
    mp->u.status.has_detail = 1;
    mp->u.status.detail = detail;
    mp->u.status.detail_len = t.n;
    if (ferhal_encode_framed(mp, out, cap, &n) != FERHAL_OK)
        return 0;
    b->seq++;
    return n;
}
