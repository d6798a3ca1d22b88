/*
 * The LED board: the model firmware_mocks/led_board.py implements, on the C codec. One colour per
 * expression category (firmware_mocks/led_board.toml); status messages say what it shows and
 * count what it could not use. Pure logic: bytes in, status frames out, no hardware.
 */
#ifndef LED_BOARD_BOARD_H
#define LED_BOARD_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "ferhal_proto.h"

#ifndef BOARD_MAX_MESSAGE
#define BOARD_MAX_MESSAGE FERHAL_DEFAULT_MAX_MESSAGE /* docs/PROTOCOL.md's serial default */
#endif

/* The longest status frame the board sends (detail <= 256 bytes). */
#define BOARD_STATUS_FRAME FERHAL_FRAME_BOUND(32u + FERHAL_MAX_SOURCE + FERHAL_MAX_DETAIL)

typedef struct {
    const char *name;
    size_t name_len;
    int category;     /* -1 before the first expression */
    uint8_t led[3];   /* the colour shown, RGB */
    uint8_t state;    /* FERHAL_STATE_ONLINE, or FERHAL_STATE_FAULT after a bad frame */
    uint32_t shown;   /* expressions applied */
    uint32_t seq;     /* of the next status message */
    uint32_t lost;    /* bytes the UART ring dropped (set by the caller) */
    ferhal_deframer rx;
    ferhal_message msg;                  /* the last message in, or the status going out */
    char detail[FERHAL_MAX_DETAIL];      /* kept here, not on the stack */
    uint8_t rx_buf[BOARD_MAX_MESSAGE + 2u];
} led_board;

void board_init(led_board *b, const char *name);

/* Take one received byte; 1 when the board has something new to report (send board_status now). */
int board_push(led_board *b, uint8_t byte);

/* The next status message, framed, into out[0..cap); returns its length (0 if out is too small). */
size_t board_status(led_board *b, uint64_t stamp_us, uint8_t *out, size_t cap);

/* The name of category c ("off" for -1) and its colour as "#rrggbb". */
const char *board_category_name(int c);

#endif
