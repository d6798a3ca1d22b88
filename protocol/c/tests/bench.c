/* Micro-benchmark of the C codec (used by bench/c_codec.py): ns per operation on the spec example
 * expression and a 320x240 JPEG-sized frame message. Prints "name ns_per_op" lines. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "ferhal_proto.h"

static volatile size_t sink;

static double now_s(void)
{
    return (double)clock() / CLOCKS_PER_SEC;
}

#define RUN(label, n, body)                                                            \
    do {                                                                               \
        long i_;                                                                       \
        double t0_ = now_s(), dt_;                                                     \
        for (i_ = 0; i_ < (n); i_++) {                                                 \
            body;                                                                      \
        }                                                                              \
        dt_ = now_s() - t0_;                                                           \
        printf("%s %.1f\n", label, dt_ * 1e9 / (double)(n));                           \
    } while (0)

int main(int argc, char **argv)
{
    long n = argc > 1 ? atol(argv[1]) : 1000000L;
    static uint8_t buf[32768], framed[32768], rxbuf[32768], image[20000];
    ferhal_message m, out;
    ferhal_deframer d;
    size_t len = 0, flen = 0, i;

    ferhal_message_init(&m, FERHAL_KIND_EXPRESSION);
    m.seq = 7;
    m.stamp = 1700000000000000u;
    m.source = "esr9";
    m.source_len = 4;
    m.u.expr.category = FERHAL_HAPPY;
    m.u.expr.confidence = 0.875f;
    m.u.expr.present = FERHAL_HAS_CONFIDENCE;

    RUN("expression_encode", n, (ferhal_encode(&m, buf, sizeof buf, &len), sink += len));
    RUN("expression_decode", n, (sink += (size_t)ferhal_decode(buf, len, &out)));
    RUN("expression_encode_framed", n, (ferhal_encode_framed(&m, framed, sizeof framed, &flen), sink += flen));
    ferhal_deframer_init(&d, rxbuf, sizeof rxbuf);
    RUN("expression_deframe_decode", n, {
        for (i = 0; i < flen; i++)
            sink += (size_t)ferhal_deframer_push(&d, framed[i], &out);
    });

    for (i = 0; i < sizeof image; i++)
        image[i] = (uint8_t)(i * 131u + 7u);
    ferhal_message_init(&m, FERHAL_KIND_FRAME);
    m.seq = 1;
    m.stamp = 1700000000000000u;
    m.source = "cam0";
    m.source_len = 4;
    m.u.frame.width = 320;
    m.u.frame.height = 240;
    m.u.frame.encoding = FERHAL_ENC_JPEG;
    m.u.frame.data = image;
    m.u.frame.data_len = sizeof image;
    RUN("jpeg20k_encode", n / 100, (ferhal_encode(&m, buf, sizeof buf, &len), sink += len));
    RUN("jpeg20k_decode", n / 100, (sink += (size_t)ferhal_decode(buf, len, &out)));
    RUN("jpeg20k_encode_framed", n / 100, (ferhal_encode_framed(&m, framed, sizeof framed, &flen), sink += flen));
    RUN("jpeg20k_deframe_decode", n / 100, {
        for (i = 0; i < flen; i++)
            sink += (size_t)ferhal_deframer_push(&d, framed[i], &out);
    });
    return d.dropped == 0 ? 0 : 1;
}
