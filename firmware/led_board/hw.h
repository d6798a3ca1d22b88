/* The few LM3S6965 and Cortex-M registers the LED board touches (Stellaris data sheet, ARMv7-M ARM). */
#ifndef LED_BOARD_HW_H
#define LED_BOARD_HW_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(uintptr_t)(addr))

/* system control: run-mode clock gating */
#define SYSCTL_RCGC1 REG(0x400FE104u) /* bit 0: UART0 */
#define SYSCTL_RCGC2 REG(0x400FE108u) /* bit 0: GPIO port A (UART0 pins PA0/PA1) */

/* UART0 (a PL011) */
#define UART0_BASE 0x4000C000u
#define UART_DR REG(UART0_BASE + 0x000u)
#define UART_FR REG(UART0_BASE + 0x018u)
#define UART_IBRD REG(UART0_BASE + 0x024u)
#define UART_FBRD REG(UART0_BASE + 0x028u)
#define UART_LCRH REG(UART0_BASE + 0x02Cu)
#define UART_CTL REG(UART0_BASE + 0x030u)
#define UART_IFLS REG(UART0_BASE + 0x034u)
#define UART_IM REG(UART0_BASE + 0x038u)
#define UART_ICR REG(UART0_BASE + 0x044u)
#define UART_FR_RXFE (1u << 4)
#define UART_FR_TXFF (1u << 5)
#define UART_INT_RX (1u << 4)
#define UART_INT_RT (1u << 6)
#define UART_INT_ERR (0xFu << 7) /* framing, parity, break, overrun */
#define UART0_IRQ 5

/* Cortex-M system timer and interrupt controller */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define NVIC_ISER0 REG(0xE000E100u)

/* The core clock after reset: the LM3S6965's main oscillator, PLL bypassed (QEMU models the same). */
#ifndef CORE_CLOCK_HZ
#define CORE_CLOCK_HZ 12000000u
#endif

static inline void irq_disable(void) { __asm volatile("cpsid i" ::: "memory"); }
static inline void irq_enable(void) { __asm volatile("cpsie i" ::: "memory"); }
static inline void wait_for_interrupt(void) { __asm volatile("wfi" ::: "memory"); }

#endif
