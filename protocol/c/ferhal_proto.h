/*
 * ferhal protocol v1 for firmware: a strict CBOR codec for the three message kinds and the
 * byte-stream framing (COBS + CRC-16/CCITT-FALSE), as docs/PROTOCOL.md specifies.
 *
 * Compile-time option: -DFERHAL_NO_FRAMES leaves frame messages (kind 2) out, for a board that
 * only takes expressions and sends statuses; a frame then decodes and encodes as
 * FERHAL_E_UNSUPPORTED ("unsupported-kind"). The byte-stream framing stays.
 *
 * C99; no dynamic memory; uses nothing from libc beyond <stdint.h>, <stddef.h> and <string.h>;
 * no recursion. Decoded strings and frame data point into the caller's buffer (no copy).
 */
#ifndef FERHAL_PROTO_H
#define FERHAL_PROTO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define FERHAL_PROTOCOL_VERSION 1

/* ---- result codes: 0 is success, negative values are errors (ferhal_strerror names them) ---- */
enum {
    FERHAL_OK = 0,
    FERHAL_E_NOT_A_MAP = -1,      /* the input is not a CBOR map (or is empty) */
    FERHAL_E_TRUNCATED = -2,      /* the input ends inside an item, or a length claims more than it holds */
    FERHAL_E_TRAILING = -3,       /* bytes after the message */
    FERHAL_E_INDEFINITE = -4,     /* an indefinite-length item */
    FERHAL_E_TAG = -5,            /* a CBOR tag */
    FERHAL_E_MISSING_KEY = -6,    /* a required key is absent */
    FERHAL_E_OUT_OF_RANGE = -7,   /* a known key's value is outside its range */
    FERHAL_E_WRONG_TYPE = -8,     /* a known key's value (or a map key) has the wrong type */
    FERHAL_E_BAD_UTF8 = -9,       /* a text string that is not valid UTF-8 */
    FERHAL_E_DUPLICATE_KEY = -10, /* a map holds the same key twice */
    FERHAL_E_TOO_DEEP = -11,      /* containers nested deeper than 2 */
    FERHAL_E_BAD_RAW_SIZE = -12,  /* frame data size does not match width x height x channels */
    FERHAL_E_MALFORMED = -13,     /* reserved additional info, stray break, bad simple value */
    FERHAL_E_BUFFER = -14,        /* the output buffer is too small */
    FERHAL_E_ARG = -15,           /* a NULL pointer or an unusable argument */
    FERHAL_E_COBS = -16,          /* framing: a COBS group runs past the frame's end */
    FERHAL_E_CRC = -17,           /* framing: CRC mismatch */
    FERHAL_E_SHORT = -18,         /* framing: fewer than 3 bytes after COBS */
    FERHAL_E_SIZE = -19,          /* framing: frame longer than the receive buffer */
    FERHAL_E_TOO_MANY_UNKNOWN = -20, /* over FERHAL_MAX_UNKNOWN_KEYS unknown keys, or a nested map
                                        of over FERHAL_MAX_NESTED_PAIRS pairs */
    FERHAL_E_UNSUPPORTED = -21    /* a frame message, in a build with -DFERHAL_NO_FRAMES */
};

/* ---- message kinds, frame encodings, states ---- */
enum { FERHAL_KIND_EXPRESSION = 1, FERHAL_KIND_FRAME = 2, FERHAL_KIND_STATUS = 3 };
enum {
    FERHAL_ENC_JPEG = 0, FERHAL_ENC_PNG = 1, FERHAL_ENC_BGR8 = 2, FERHAL_ENC_RGB8 = 3, FERHAL_ENC_MONO8 = 4
};
enum { FERHAL_STATE_OFFLINE = 0, FERHAL_STATE_ONLINE = 1, FERHAL_STATE_FAULT = 2 };
enum {
    FERHAL_NEUTRAL = 0, FERHAL_HAPPY = 1, FERHAL_SAD = 2, FERHAL_SURPRISE = 3,
    FERHAL_FEAR = 4, FERHAL_DISGUST = 5, FERHAL_ANGER = 6, FERHAL_CONTEMPT = 7
};

/* Bits of ferhal_expression.present: which optional fields are set. */
#define FERHAL_HAS_CONFIDENCE 0x01u
#define FERHAL_HAS_VOTES 0x02u
#define FERHAL_HAS_SCORES 0x04u
#define FERHAL_HAS_VALENCE 0x08u
#define FERHAL_HAS_AROUSAL 0x10u
#define FERHAL_HAS_FACE 0x20u
#define FERHAL_HAS_FRAME 0x40u
#define FERHAL_HAS_RAW 0x80u

#define FERHAL_MAX_SOURCE 32u
#define FERHAL_MAX_DETAIL 256u
#define FERHAL_MAX_DIMENSION 16384u
#define FERHAL_DEFAULT_MAX_MESSAGE 4096u
/* Decode bounds (docs/PROTOCOL.md, identical in the Python codec): keys the decoder does not know,
 * per message, and pairs in a map nested inside the message. They keep decode work linear. */
#define FERHAL_MAX_UNKNOWN_KEYS 32u
#define FERHAL_MAX_NESTED_PAIRS 32u

#ifdef FERHAL_COUNT_STEPS
/* Test builds only: item heads read plus key comparisons made, summed over every decode. */
extern unsigned long ferhal_steps;
#endif

/* Kind 1. Real values hold binary16 values (the decoder rounds to them; the encoder rounds). */
typedef struct {
    uint8_t category;   /* 0..7 */
    uint8_t raw;        /* 0..7, if FERHAL_HAS_RAW */
    uint16_t present;   /* FERHAL_HAS_* bits */
    float confidence;   /* 0..1 */
    float valence;      /* -1..1 */
    float arousal;      /* 0..1 */
    float scores[8];    /* each 0..1 */
    uint64_t votes[8];
    uint64_t face[4];   /* x, y, w, h */
    uint64_t frame;
} ferhal_expression;

/* Kind 2. data points into the decoded buffer (or, when encoding, into the caller's image). */
typedef struct {
    uint16_t width;     /* 1..16384 */
    uint16_t height;    /* 1..16384 */
    uint8_t encoding;   /* FERHAL_ENC_* */
    const uint8_t *data;
    size_t data_len;
} ferhal_frame;

/* Kind 3. detail is UTF-8, not NUL-terminated; has_detail distinguishes absent from "". */
typedef struct {
    uint8_t state;      /* FERHAL_STATE_* */
    uint8_t has_detail;
    const char *detail;
    size_t detail_len;  /* <= 256 */
} ferhal_status;

typedef struct {
    uint8_t kind;       /* FERHAL_KIND_* */
    uint32_t seq;
    uint64_t stamp;     /* microseconds since the Unix epoch */
    const char *source; /* 1..32 bytes of [a-z0-9_.-], not NUL-terminated */
    size_t source_len;
    union {
        ferhal_expression expr;
        ferhal_frame frame;
        ferhal_status status;
    } u;
} ferhal_message;

/* The rule name of a result code ("ok", "truncated", "wrong-type", ...). */
const char *ferhal_strerror(int code);

/* Clear *m and set its kind (a convenient start for building a message to encode). */
void ferhal_message_init(ferhal_message *m, int kind);

/*
 * Encode *m as core-deterministic CBOR into out[0..cap). Validates the message first.
 * *out_len receives the encoded size even when FERHAL_E_BUFFER is returned, so
 * ferhal_encode(m, NULL, 0, &n) measures. Returns FERHAL_OK or a negative code.
 */
int ferhal_encode(const ferhal_message *m, uint8_t *out, size_t cap, size_t *out_len);

/*
 * Decode one message from buf[0..len), strictly. Strings and frame data in *m point into buf.
 * Returns FERHAL_OK or a negative code; on error *m is unspecified.
 */
int ferhal_decode(const uint8_t *buf, size_t len, ferhal_message *m);

/* ---- floats: IEEE 754 binary16 <-> binary32, round to nearest even ---- */
uint16_t ferhal_half_from_float(float x);
float ferhal_half_to_float(uint16_t h);

/* ---- stream framing: frame = COBS(message CRC16-big-endian) 0x00 ---- */

/* CRC-16/CCITT-FALSE (poly 0x1021, no reflection, no final xor); start with crc = 0xFFFF. */
uint16_t ferhal_crc16(const uint8_t *data, size_t len, uint16_t crc);

/* The longest message that can be framed: its frame size still fits in a size_t (odd, so that
 * the halved comparison below, which keeps -Wtype-limits quiet for constant 0, is exact). */
#define FERHAL_FRAME_MAX_MSG ((size_t)(SIZE_MAX / 256u * 254u + 1u))

/* The largest frame a message of msg_len bytes can need, delimiter included; SIZE_MAX (which no
 * buffer can hold, so framing then reports FERHAL_E_BUFFER) for msg_len over FERHAL_FRAME_MAX_MSG,
 * where the sum would wrap around on a 32-bit target. */
#define FERHAL_FRAME_BOUND(msg_len) \
    ((size_t)(msg_len) / 2u > FERHAL_FRAME_MAX_MSG / 2u ? (size_t)SIZE_MAX \
                                              : (size_t)(msg_len) + 3u + ((size_t)(msg_len) + 2u) / 254u + 1u)

/* Frame message bytes msg[0..len) into out (must not overlap msg). */
int ferhal_frame_bytes(const uint8_t *msg, size_t len, uint8_t *out, size_t cap, size_t *out_len);

/* Encode and frame *m into out in one buffer (no scratch space needed). */
int ferhal_encode_framed(const ferhal_message *m, uint8_t *out, size_t cap, size_t *out_len);

/*
 * Incremental receiver. The caller provides the buffer: a buffer of cap bytes receives messages
 * of up to cap - 2 bytes (the CRC takes two). Bad frames are dropped and counted by reason, and
 * the receiver resynchronises at the next 0x00.
 */
typedef struct {
    uint8_t *buf;
    size_t cap;
    size_t len;         /* decoded bytes of the frame being received */
    size_t msg_len;     /* after a message: its length in buf (without the CRC) */
    uint8_t group_left; /* COBS: data bytes left in the current group */
    uint8_t group_code; /* COBS: the current group's code byte (0 before the first) */
    uint8_t overflow;   /* the current frame outgrew buf: skip to the next 0x00 */
    uint8_t in_frame;   /* a byte other than 0x00 has been seen since the last delimiter */
    uint32_t frames;    /* good messages delivered */
    uint32_t dropped;   /* bad frames, all reasons */
    uint32_t err_cobs, err_crc, err_short, err_size, err_decode;
    int last_error;     /* the code of the last dropped frame */
} ferhal_deframer;

/* Set up a receiver over buf[0..cap); cap must be at least 3. */
int ferhal_deframer_init(ferhal_deframer *d, uint8_t *buf, size_t cap);

/* Forget a partial frame (e.g. after the link was reopened); counters are kept. */
void ferhal_deframer_reset(ferhal_deframer *d);

/*
 * Take one byte. Returns 1 when it completed a good frame: then the message bytes are
 * d->buf[0..d->msg_len) and, if m is not NULL, *m is the decoded message (pointing into d->buf,
 * valid until the next byte is pushed). Returns 0 when more bytes are needed, and a negative
 * code when it completed a bad frame (which is dropped and counted). With m == NULL the frame
 * is only checked for COBS and CRC, not decoded.
 */
int ferhal_deframer_push(ferhal_deframer *d, uint8_t byte, ferhal_message *m);

/*
 * Take bytes data[0..len) until the first good message: returns how many bytes were consumed
 * and sets *got to 1 if a message is in *m (as for ferhal_deframer_push), else 0. Call again
 * with the rest of the chunk. Bad frames on the way are dropped and counted.
 */
size_t ferhal_deframer_feed(ferhal_deframer *d, const uint8_t *data, size_t len, ferhal_message *m, int *got);

#ifdef __cplusplus
}
#endif

#endif /* FERHAL_PROTO_H */
