/* UART0: interrupt-driven receive into a ring buffer, polled transmit. */
#ifndef LED_BOARD_UART_H
#define LED_BOARD_UART_H

#include <stddef.h>
#include <stdint.h>

#ifndef UART_RX_RING
#define UART_RX_RING 1024u /* a power of two */
#endif

void uart_init(uint32_t baud);
/* Take one received byte: 1 if there was one. */
int uart_rx_pop(uint8_t *byte);
/* Nothing received and not yet taken. */
int uart_rx_empty(void);
/* Bytes lost because the ring was full (the main loop fell behind). */
uint32_t uart_rx_lost(void);
/* Send n bytes, waiting while the transmit FIFO is full. */
void uart_write(const uint8_t *data, size_t n);

#endif
