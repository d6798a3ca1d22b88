/*
 * Instruction counts of the codec on the Cortex-M3, for bench/firmware.py: run under QEMU with
 * `-icount shift=0` (one instruction = 1 ns of virtual time) and SysTick on the core clock. A loop
 * of a known instruction count calibrates ticks per instruction; each operation then runs REPS
 * times between two SysTick readings. Prints "insns <name> <count>" lines on UART0 and exits
 * through semihosting.
 */
#include <string.h>

#include "ferhal_proto.h"
#include "hw.h"

#ifndef REPS
#define REPS 1000u
#endif

/* docs/PROTOCOL.md's example expression (spec-example), and the full expression of valid.json */
static const uint8_t SPEC[] = {0xa6, 0x00, 0x01, 0x01, 0x07, 0x02, 0x1b, 0x00, 0x06, 0x0a, 0x24, 0x18, 0x1e,
                               0x40, 0x00, 0x03, 0x64, 0x65, 0x73, 0x72, 0x39, 0x0a, 0x01, 0x0b, 0xf9, 0x3b, 0x00};
static uint8_t FULL[128];
static size_t full_len;
static uint8_t out[160];
static ferhal_message msg, full;
static uint8_t rx_buf[258];
static ferhal_deframer rx;
static uint8_t framed[64];
static size_t framed_len;
volatile int sink;

void uart0_handler(void) {}
void systick_handler(void) {}

static void uart_puts(const char *s)
{
    while (*s) {
        while (UART_FR & UART_FR_TXFF) {
        }
        UART_DR = (uint32_t)(uint8_t)*s++;
    }
}

static void uart_putu(uint32_t v)
{
    char d[11];
    int i = 10;
    d[i] = 0;
    do {
        d[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v);
    uart_puts(d + i);
}

static uint32_t now(void)
{
    return SYST_CVR; /* counts down */
}

static uint32_t elapsed(uint32_t t0, uint32_t t1)
{
    return (t0 - t1) & 0xFFFFFFu;
}

/* 2 * n instructions (plus a handful): subs + bne per turn */
static void __attribute__((noinline)) spin(uint32_t n)
{
    __asm volatile("1: subs %0, %0, #1\n bne 1b" : "+r"(n) : : "cc");
}

static void report(const char *name, uint32_t ticks, uint32_t calib_ticks, uint32_t calib_insns)
{
    /* instructions per repetition = ticks / REPS * calib_insns / calib_ticks, rounded */
    uint64_t num = (uint64_t)ticks * calib_insns, den = (uint64_t)calib_ticks * REPS;
    uart_puts("insns ");
    uart_puts(name);
    uart_puts(" ");
    uart_putu((uint32_t)((num + den / 2u) / den));
    uart_puts("\n");
}

static void semihosting_exit(void)
{
    register uint32_t r0 __asm("r0") = 0x18u;      /* SYS_EXIT */
    register uint32_t r1 __asm("r1") = 0x20026u;   /* ADP_Stopped_ApplicationExit */
    __asm volatile("bkpt 0xab" : : "r"(r0), "r"(r1));
}

int main(void)
{
    uint32_t t0, calib, i, ticks;
    const uint32_t calib_insns = 2u * 200000u;
    UART_LCRH = 3u << 5;
    UART_CTL = (1u << 0) | (1u << 8) | (1u << 9);
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0;
    SYST_CSR = 5u; /* core clock, no interrupt */

    t0 = now();
    spin(200000u);
    calib = elapsed(t0, now());

    /* the full expression, encoded by the codec itself */
    ferhal_message_init(&full, FERHAL_KIND_EXPRESSION);
    full.seq = 4294967295u;
    full.stamp = 1700000000000000u;
    full.source = "esr9";
    full.source_len = 4;
    full.u.expr.category = 6;
    full.u.expr.present = 0xffu;
    full.u.expr.confidence = 0.5f;
    full.u.expr.valence = -0.5f;
    full.u.expr.arousal = 0.75f;
    for (i = 0; i < 8u; i++) {
        full.u.expr.scores[i] = 0.125f;
        full.u.expr.votes[i] = i;
    }
    full.u.expr.face[2] = 300;
    full.u.expr.frame = 65536;
    full.u.expr.raw = 5;
    if (ferhal_encode(&full, FULL, sizeof FULL, &full_len) != FERHAL_OK || ferhal_decode(SPEC, sizeof SPEC, &msg))
        uart_puts("error setting up\n");

    t0 = now();
    for (i = 0; i < REPS; i++)
        sink += ferhal_decode(SPEC, sizeof SPEC, &msg);
    report("decode_expression", elapsed(t0, now()), calib, calib_insns);

    t0 = now();
    for (i = 0; i < REPS; i++)
        sink += ferhal_decode(FULL, full_len, &msg);
    report("decode_expression_full", elapsed(t0, now()), calib, calib_insns);

    (void)ferhal_decode(SPEC, sizeof SPEC, &msg);
    t0 = now();
    for (i = 0; i < REPS; i++) {
        size_t n;
        sink += ferhal_encode(&msg, out, sizeof out, &n);
    }
    report("encode_expression", elapsed(t0, now()), calib, calib_insns);

    t0 = now();
    for (i = 0; i < REPS; i++) {
        size_t n;
        sink += ferhal_encode(&full, out, sizeof out, &n);
    }
    report("encode_expression_full", elapsed(t0, now()), calib, calib_insns);

    t0 = now();
    for (i = 0; i < REPS; i++) {
        size_t n;
        sink += ferhal_encode_framed(&msg, out, sizeof out, &n);
    }
    report("encode_framed_expression", elapsed(t0, now()), calib, calib_insns);

    (void)ferhal_encode_framed(&msg, framed, sizeof framed, &framed_len);
    (void)ferhal_deframer_init(&rx, rx_buf, sizeof rx_buf);
    t0 = now();
    for (i = 0; i < REPS; i++) {
        size_t k;
        for (k = 0; k < framed_len; k++)
            sink += ferhal_deframer_push(&rx, framed[k], &msg);
    }
    ticks = elapsed(t0, now());
    report("deframe_decode_expression", ticks, calib, calib_insns);
    uart_puts("frames ");
    uart_putu(rx.frames);
    uart_puts(" bytes ");
    uart_putu((uint32_t)framed_len);
    uart_puts("\ndone\n");
    semihosting_exit();
    for (;;) {
    }
}
