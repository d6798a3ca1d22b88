/*
 * The LED board firmware for the LM3S6965 (QEMU lm3s6965evb): status "online" at boot, then a
 * status on every change of what it shows, on the first of a run of bad frames (state fault,
 * with the counters), and every HEARTBEAT_MS. Sleeps (WFI) when there is nothing to do.
 */
#include "board.h"
#include "hw.h"
#include "uart.h"

#ifndef BOARD_NAME
#define BOARD_NAME "ledboard"
#endif
#ifndef HEARTBEAT_MS
#define HEARTBEAT_MS 5000u
#endif
#ifndef BAUD
#define BAUD 115200u
#endif

static volatile uint32_t ticks_ms;
static led_board board;
static uint8_t tx[BOARD_STATUS_FRAME];

void systick_handler(void)
{
    ticks_ms++;
}

static void send_status(void)
{
    size_t n;
    board.lost = uart_rx_lost();
    n = board_status(&board, (uint64_t)ticks_ms * 1000u, tx, sizeof tx);
    uart_write(tx, n);
}

int main(void)
{
    uint32_t last_beat;
    SYST_RVR = CORE_CLOCK_HZ / 1000u - 1u;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* core clock, interrupt, enable */
    uart_init(BAUD);
    board_init(&board, BOARD_NAME);
    send_status();
    last_beat = ticks_ms;
    for (;;) {
        uint8_t byte;
        while (uart_rx_pop(&byte))
            if (board_push(&board, byte))
                send_status();
        if (ticks_ms - last_beat >= HEARTBEAT_MS) {
            last_beat += HEARTBEAT_MS;
            if (ticks_ms - last_beat >= HEARTBEAT_MS)
                last_beat = ticks_ms; /* fell far behind: no burst of catch-up beats */
            send_status();
        }
        irq_disable();
        if (uart_rx_empty())
            wait_for_interrupt(); /* a pending interrupt wakes it even with interrupts masked */
        irq_enable();
    }
}
