/* The example of protocol/c/README.md as a program: a status message encoded and framed, then
 * received byte by byte by a deframer, and an expression from the host shown. Exit 0 on success. */
#include <string.h>

#include "ferhal_proto.h"

static unsigned shown = 9;
static uint8_t rx_buf[256 + 2]; /* messages up to 256 bytes */
static ferhal_deframer rx;

static void on_uart_byte(uint8_t b)
{
    ferhal_message in;
    int rc = ferhal_deframer_push(&rx, b, &in);
    if (rc == 1 && in.kind == FERHAL_KIND_EXPRESSION)
        shown = in.u.expr.category; /* in points into rx_buf until the next push */
}

int main(void)
{
    /* docs/PROTOCOL.md's example expression, framed, as a host would send it */
    static const uint8_t from_host[] = {
        0x02, 0xa6, 0x06, 0x01, 0x01, 0x07, 0x02, 0x1b, 0x07, 0x06, 0x0a, 0x24, 0x18, 0x1e, 0x40, 0x0c,
        0x03, 0x64, 0x65, 0x73, 0x72, 0x39, 0x0a, 0x01, 0x0b, 0xf9, 0x3b, 0x03, 0x66, 0xee, 0x00};
    ferhal_message m;
    uint8_t out[64];
    size_t n = 0, i;
    ferhal_message_init(&m, FERHAL_KIND_STATUS);
    m.seq = 1;
    m.stamp = 1700000000000000u;
    m.source = "ledboard";
    m.source_len = 8;
    m.u.status.state = FERHAL_STATE_ONLINE;
    if (ferhal_encode_framed(&m, out, sizeof out, &n) != FERHAL_OK)
        return 1;
    ferhal_deframer_init(&rx, rx_buf, sizeof rx_buf);
    for (i = 0; i < n; i++) /* our own status comes back through a deframer */
        on_uart_byte(out[i]);
    if (rx.frames != 1 || shown != 9)
        return 2;
    for (i = 0; i < sizeof from_host; i++)
        on_uart_byte(from_host[i]);
    return (rx.frames == 2 && rx.dropped == 0 && shown == FERHAL_HAPPY) ? 0 : 3;
}
