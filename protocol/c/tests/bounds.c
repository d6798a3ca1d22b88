/*
 * Size arithmetic near SIZE_MAX (issue 18 item 13): FERHAL_FRAME_BOUND and the encoder must
 * saturate, never wrap, on 32-bit targets (and 64-bit ones). Prints one line per check and
 * "done <failures>"; exits non-zero when a check fails. Built with -m32 by tests/embedded.
 */
#include <stdio.h>
#include <stdint.h>
#include <string.h>

#include "ferhal_proto.h"

static int failures;

static void check(int ok, const char *what)
{
    printf("%s %s\n", ok ? "ok" : "FAIL", what);
    if (!ok)
        failures++;
}

int main(void)
{
    static uint8_t small[64], out[64];
    size_t n = 0;
    int rc;
    ferhal_message m;

    printf("size_t %u bits\n", (unsigned)(sizeof(size_t) * 8u));
    check(FERHAL_FRAME_BOUND(0) == 4u, "bound(0) is 4");
    check(FERHAL_FRAME_BOUND(252) == 257u, "bound(252) is 257");
    check(FERHAL_FRAME_BOUND(253) == 258u, "bound(253) is 258");
    check(FERHAL_FRAME_BOUND(FERHAL_FRAME_MAX_MSG) > FERHAL_FRAME_MAX_MSG, "bound(max) does not wrap");
    check(FERHAL_FRAME_BOUND(FERHAL_FRAME_MAX_MSG + 1u) == SIZE_MAX, "bound(max + 1) saturates");
    check(FERHAL_FRAME_BOUND(SIZE_MAX - 3u) == SIZE_MAX, "bound(SIZE_MAX - 3) saturates");
    check(FERHAL_FRAME_BOUND(SIZE_MAX) == SIZE_MAX, "bound(SIZE_MAX) saturates");

    /* a caller claiming a huge message and a huge buffer: refused before any byte is read */
    rc = ferhal_frame_bytes(small, SIZE_MAX - 3u, out, SIZE_MAX, &n);
    check(rc == FERHAL_E_BUFFER && n == SIZE_MAX, "frame_bytes(SIZE_MAX - 3) refused");
    rc = ferhal_frame_bytes(small, FERHAL_FRAME_MAX_MSG + 1u, out, SIZE_MAX, &n);
    check(rc == FERHAL_E_BUFFER, "frame_bytes(max + 1) refused");

    /* a JPEG frame whose data length is near SIZE_MAX: its encoded size cannot be represented */
    ferhal_message_init(&m, FERHAL_KIND_FRAME);
    m.source = "cam";
    m.source_len = 3;
    m.u.frame.width = 1;
    m.u.frame.height = 1;
    m.u.frame.encoding = FERHAL_ENC_JPEG;
    m.u.frame.data = small;
    m.u.frame.data_len = SIZE_MAX - 20u;
    n = 0;
    rc = ferhal_encode(&m, NULL, 0, &n);
    check(rc == FERHAL_E_BUFFER && n == SIZE_MAX, "encode(data_len SIZE_MAX - 20) measures SIZE_MAX");
    rc = ferhal_encode_framed(&m, out, sizeof out, &n);
    check(rc == FERHAL_E_BUFFER, "encode_framed(data_len SIZE_MAX - 20) refused");
    m.u.frame.data_len = 10;
    rc = ferhal_encode(&m, NULL, 0, &n);
    check(rc == FERHAL_OK && n == 30u, "encode(data_len 10) measures 30");
    rc = ferhal_encode_framed(&m, out, sizeof out, &n);
    check(rc == FERHAL_OK && n == 34u && out[n - 1] == 0u, "encode_framed(data_len 10) frames 34 bytes");
    printf("done %d\n", failures);
    return failures != 0;
}
