/*
 * Reset and the vector table for a Cortex-M3/M0+ without libc start-up code: copy .data from
 * flash, zero .bss, call main. Unused interrupts land in a handler that stops (visible in a debugger).
 */
#include <stdint.h>

#include "hw.h"

extern uint32_t _data_load, _data_start, _data_end, _bss_start, _bss_end, _stack_top;

int main(void);
void reset_handler(void);

static void default_handler(void)
{
    for (;;) {
    }
}

void nmi_handler(void) __attribute__((weak, alias("default_handler")));
void hardfault_handler(void) __attribute__((weak, alias("default_handler")));
void systick_handler(void) __attribute__((weak, alias("default_handler")));
void uart0_handler(void) __attribute__((weak, alias("default_handler")));

typedef void (*vector)(void);

/* 16 system exceptions, then the LM3S6965's IRQs up to UART0 (IRQ 5). */
__attribute__((section(".vectors"), used)) static const vector vectors[16 + UART0_IRQ + 1] = {
    (vector)(uintptr_t)&_stack_top,
    reset_handler,
    nmi_handler,
    hardfault_handler,
    [11] = default_handler, /* SVCall */
    [14] = default_handler, /* PendSV */
    [15] = systick_handler,
    [16 + UART0_IRQ] = uart0_handler,
};

void reset_handler(void)
{
    uint32_t *src = &_data_load, *dst = &_data_start;
    while (dst < &_data_end)
        *dst++ = *src++;
    for (dst = &_bss_start; dst < &_bss_end;)
        *dst++ = 0;
    (void)main();
    for (;;) {
    }
}
