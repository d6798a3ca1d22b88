/*
 * UART0 driver. The receive interrupt (FIFO level or receive timeout) drains the hardware FIFO into
 * a single-producer single-consumer ring: the ISR only writes head, the main loop only writes tail,
 * so neither needs to mask the other. A full ring drops the byte and counts it.
 */
#include "uart.h"

#include "hw.h"

typedef char uart_ring_is_a_power_of_two[(UART_RX_RING & (UART_RX_RING - 1u)) == 0u ? 1 : -1];

static uint8_t ring[UART_RX_RING];
static volatile uint32_t head, tail, lost;

void uart_init(uint32_t baud)
{
    uint32_t div64 = (CORE_CLOCK_HZ * 4u + baud / 2u) / baud; /* 64 x clock / (16 x baud) */
    SYSCTL_RCGC1 |= 1u;
    SYSCTL_RCGC2 |= 1u;
    UART_CTL = 0;
    UART_IBRD = div64 >> 6;
    UART_FBRD = div64 & 63u;
    UART_LCRH = (3u << 5) | (1u << 4); /* 8 data bits, no parity, 1 stop bit, FIFOs on */
    UART_IFLS = 0;                     /* receive interrupt at 1/8 full, plus the timeout */
    UART_ICR = 0x7FFu;
    UART_IM = UART_INT_RX | UART_INT_RT;
    UART_CTL = (1u << 0) | (1u << 8) | (1u << 9); /* UARTEN, TXE, RXE */
    NVIC_ISER0 = 1u << UART0_IRQ;
}

void uart0_handler(void)
{
    UART_ICR = UART_INT_RX | UART_INT_RT | UART_INT_ERR;
    while (!(UART_FR & UART_FR_RXFE)) {
        uint8_t b = (uint8_t)UART_DR; /* the error bits above bit 7 are dropped with the cast */
        uint32_t h = head;
        if (h - tail >= UART_RX_RING) {
            lost++;
            continue;
        }
        ring[h & (UART_RX_RING - 1u)] = b;
        head = h + 1u;
    }
}

int uart_rx_pop(uint8_t *byte)
{
    uint32_t t = tail;
    if (t == head)
        return 0;
    *byte = ring[t & (UART_RX_RING - 1u)];
    tail = t + 1u;
    return 1;
}

int uart_rx_empty(void)
{
    return tail == head;
}

uint32_t uart_rx_lost(void)
{
    return lost;
}

void uart_write(const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        while (UART_FR & UART_FR_TXFF) {
        }
        UART_DR = data[i];
    }
}
