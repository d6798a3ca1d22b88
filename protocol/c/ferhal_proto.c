/*
 * ferhal protocol v1 codec and framing for firmware (see ferhal_proto.h and README.md).
 *
 * The decoder makes passes over the input with a small cursor and no recursion: containers may
 * nest only two deep (the message map and an array or map inside it), so "skip one item" is a
 * loop over at most one level of scalars. Nothing is allocated; the stack use is a few hundred
 * bytes.
 */
#include "ferhal_proto.h"

#include <string.h>

typedef char ferhal_float_is_32_bits[(sizeof(float) == 4) ? 1 : -1];

/* Helpers called from ferhal_decode stay out of line, so their cursors and items do not all
 * add up in the decoder's own stack frame (that is what bounds the worst-case stack). */
#if defined(__GNUC__)
#define NOINLINE __attribute__((noinline))
#else
#define NOINLINE
#endif

/* ====================================================================== floats */

/* Round a real given as sign, unbiased exponent e and 53-bit significand sig (hidden bit at
 * bit 52, value = sig * 2^(e-52)) to binary16, nearest even. */
static uint16_t half_round(uint16_t sign, int e, uint64_t sig)
{
    int shift;
    uint64_t q, rem, halfway;
    uint32_t h;
    if (e > 15)
        return (uint16_t)(sign | 0x7c00u);
    if (e >= -14) {
        shift = 42; /* keep 11 significant bits */
    } else {
        shift = 28 - e; /* subnormal: units of 2^-24 */
        if (shift > 62)
            return sign;
    }
    q = sig >> shift;
    rem = sig & ((UINT64_C(1) << shift) - 1u);
    halfway = UINT64_C(1) << (shift - 1);
    if (rem > halfway || (rem == halfway && (q & 1u)))
        q++;
    if (e >= -14)
        h = ((uint32_t)(e + 15) << 10) + (uint32_t)q - 1024u; /* a carry into the exponent is right */
    else
        h = (uint32_t)q; /* 1024 here is the smallest normal, also right */
    if (h >= 0x7c00u)
        return (uint16_t)(sign | 0x7c00u);
    return (uint16_t)(sign | h);
}

static uint16_t half_from_f32_bits(uint32_t b)
{
    uint16_t sign = (uint16_t)((b >> 16) & 0x8000u);
    uint32_t exp = (b >> 23) & 0xffu, man = b & 0x7fffffu;
    if (exp == 0xffu)
        return (uint16_t)(sign | 0x7c00u | (man ? (0x200u | (man >> 13)) : 0u));
    if (exp == 0u)
        return sign; /* zero, or a single subnormal far below half's range */
    return half_round(sign, (int)exp - 127, ((uint64_t)(man | 0x800000u)) << 29);
}

static uint16_t half_from_f64_bits(uint64_t b)
{
    uint16_t sign = (uint16_t)((b >> 48) & 0x8000u);
    uint32_t exp = (uint32_t)((b >> 52) & 0x7ffu);
    uint64_t man = b & ((UINT64_C(1) << 52) - 1u);
    if (exp == 0x7ffu)
        return (uint16_t)(sign | 0x7c00u | (man ? (0x200u | (uint16_t)(man >> 42)) : 0u));
    if (exp == 0u)
        return sign;
    return half_round(sign, (int)exp - 1023, man | (UINT64_C(1) << 52));
}

uint16_t ferhal_half_from_float(float x)
{
    uint32_t b;
    memcpy(&b, &x, 4);
    return half_from_f32_bits(b);
}

static uint32_t f32_bits_from_half(uint16_t h)
{
    uint32_t sign = (uint32_t)(h & 0x8000u) << 16;
    uint32_t exp = (h >> 10) & 0x1fu, man = h & 0x3ffu;
    if (exp == 0x1fu)
        return sign | 0x7f800000u | (man << 13);
    if (exp == 0u) {
        int e = -14;
        if (man == 0u)
            return sign;
        while (!(man & 0x400u)) { /* normalise a subnormal: at most 10 steps */
            man <<= 1;
            e--;
        }
        return sign | ((uint32_t)(e + 127) << 23) | ((man & 0x3ffu) << 13);
    }
    return sign | ((exp - 15u + 127u) << 23) | (man << 13);
}

float ferhal_half_to_float(uint16_t h)
{
    uint32_t b = f32_bits_from_half(h);
    float x;
    memcpy(&x, &b, 4);
    return x;
}

/* ====================================================================== UTF-8 */

static int utf8_valid(const uint8_t *s, size_t n)
{
    size_t i = 0;
    while (i < n) {
        uint8_t c = s[i];
        size_t k;
        uint8_t lo = 0x80u, hi = 0xbfu;
        if (c < 0x80u) {
            i++;
            continue;
        }
        if (c >= 0xc2u && c <= 0xdfu)
            k = 1;
        else if (c >= 0xe0u && c <= 0xefu) {
            k = 2;
            if (c == 0xe0u)
                lo = 0xa0u;
            else if (c == 0xedu)
                hi = 0x9fu; /* no surrogates */
        } else if (c >= 0xf0u && c <= 0xf4u) {
            k = 3;
            if (c == 0xf0u)
                lo = 0x90u;
            else if (c == 0xf4u)
                hi = 0x8fu;
        } else
            return 0;
        if (n - i - 1 < k)
            return 0;
        if (s[i + 1] < lo || s[i + 1] > hi)
            return 0;
        if (k >= 2 && (s[i + 2] & 0xc0u) != 0x80u)
            return 0;
        if (k == 3 && (s[i + 3] & 0xc0u) != 0x80u)
            return 0;
        i += k + 1;
    }
    return 1;
}

/* ====================================================================== CBOR reading */

typedef struct {
    const uint8_t *p;
    size_t pos;
    size_t end;
    uint8_t trusted; /* re-reading input already checked: text is not validated again */
} reader;

/* One item's head. For strings val is the length and payload the offset of the bytes; for
 * containers val is the item count; for floats fbits holds the bits widened to binary64. */
typedef struct {
    uint8_t major;
    uint8_t ai;
    uint64_t val;
    size_t payload;
} item;

#define MAX_DEPTH 2

#ifdef FERHAL_COUNT_STEPS
unsigned long ferhal_steps;
#define STEP() (ferhal_steps++)
#else
#define STEP() ((void)0)
#endif

/* Read the head of the item at r->pos and move past it (and past a string's bytes). depth is
 * how many containers enclose the item. Checks everything the Python codec checks while parsing:
 * reserved/indefinite forms, tags, lengths that run past the end, UTF-8, nesting. */
static int read_head(reader *r, item *it, int depth)
{
    uint8_t ib;
    size_t left;
    STEP();
    if (r->pos >= r->end)
        return FERHAL_E_TRUNCATED;
    ib = r->p[r->pos++];
    if (ib < 0x18u) { /* a small unsigned integer: most keys and values, so the short way */
        it->major = 0;
        it->ai = ib;
        it->val = ib;
        it->payload = r->pos;
        return FERHAL_OK;
    }
    it->major = (uint8_t)(ib >> 5);
    it->ai = (uint8_t)(ib & 0x1fu);
    left = r->end - r->pos;
    if (it->ai < 24u) {
        it->val = it->ai;
    } else if (it->ai <= 27u) {
        size_t n = (size_t)1 << (it->ai - 24u), i;
        uint64_t v = 0;
        if (left < n)
            return FERHAL_E_TRUNCATED;
        for (i = 0; i < n; i++)
            v = (v << 8) | r->p[r->pos + i];
        r->pos += n;
        it->val = v;
    } else if (it->ai == 31u) {
        if (it->major >= 2u && it->major <= 5u)
            return FERHAL_E_INDEFINITE;
        return FERHAL_E_MALFORMED;
    } else {
        return FERHAL_E_MALFORMED;
    }
    left = r->end - r->pos;
    it->payload = r->pos;
    switch (it->major) {
    case 2:
    case 3:
        if (it->val > left)
            return FERHAL_E_TRUNCATED;
        if (it->major == 3 && !r->trusted && !utf8_valid(r->p + r->pos, (size_t)it->val))
            return FERHAL_E_BAD_UTF8;
        r->pos += (size_t)it->val;
        return FERHAL_OK;
    case 4:
        if (depth >= MAX_DEPTH)
            return FERHAL_E_TOO_DEEP;
        if (it->val > left)
            return FERHAL_E_TRUNCATED;
        return FERHAL_OK;
    case 5:
        if (depth >= MAX_DEPTH)
            return FERHAL_E_TOO_DEEP;
        if (it->val > left / 2u)
            return FERHAL_E_TRUNCATED;
        return FERHAL_OK;
    case 6:
        return FERHAL_E_TAG;
    case 7:
        if (it->ai == 24u && it->val < 32u)
            return FERHAL_E_MALFORMED;
        return FERHAL_OK;
    default:
        return FERHAL_OK;
    }
}

/* ---- scalar values as map keys: equality the way the reference (Python) codec sees it:
 * 1 == 1.0 == true, 0 == -0.0 == false, null == undefined, text and bytes by content. */
enum { K_INT, K_FLOAT, K_NONE, K_TEXT, K_BYTES, K_OTHER };
typedef struct {
    uint8_t cls;
    uint8_t neg;    /* K_INT: value is -(mag + 1) */
    uint64_t mag;   /* K_INT magnitude, K_FLOAT binary64 bits */
    const uint8_t *s;
    size_t n;
} keyval;

static uint64_t f64_from_f32_bits(uint32_t b)
{
    uint64_t sign = (uint64_t)(b >> 31) << 63;
    uint32_t e = (b >> 23) & 0xffu, m = b & 0x7fffffu;
    int ex;
    if (e == 0xffu)
        return sign | (UINT64_C(0x7ff) << 52) | ((uint64_t)m << 29);
    if (e == 0u) {
        if (m == 0u)
            return sign;
        ex = -126;
        while (!(m & 0x800000u)) { /* normalise a subnormal: at most 23 steps */
            m <<= 1;
            ex--;
        }
        return sign | ((uint64_t)(ex + 1023) << 52) | ((uint64_t)(m & 0x7fffffu) << 29);
    }
    return sign | ((uint64_t)(e - 127u + 1023u) << 52) | ((uint64_t)m << 29);
}

/* The binary64 bits of a float item (half, single or double). */
static uint64_t f64_bits_of(const item *it)
{
    if (it->ai == 25u)
        return f64_from_f32_bits(f32_bits_from_half((uint16_t)it->val));
    if (it->ai == 26u)
        return f64_from_f32_bits((uint32_t)it->val);
    return it->val;
}

static void key_of(const reader *r, const item *it, keyval *k)
{
    k->cls = K_OTHER;
    k->neg = 0;
    k->mag = it->val;
    k->s = r->p + it->payload;
    k->n = (size_t)it->val;
    switch (it->major) {
    case 0:
        k->cls = K_INT;
        return;
    case 1:
        k->cls = K_INT;
        k->neg = 1;
        return;
    case 2:
        k->cls = K_BYTES;
        return;
    case 3:
        k->cls = K_TEXT;
        return;
    case 7:
        if (it->ai < 24u && (it->val == 20u || it->val == 21u)) {
            k->cls = K_INT;
            k->mag = it->val - 20u;
        } else if (it->ai < 24u && (it->val == 22u || it->val == 23u)) {
            k->cls = K_NONE;
        } else if (it->ai >= 25u && it->ai <= 27u) {
            uint64_t b = f64_bits_of(it);
            uint32_t e = (uint32_t)((b >> 52) & 0x7ffu);
            uint64_t m = b & ((UINT64_C(1) << 52) - 1u);
            int neg = (int)(b >> 63);
            k->cls = K_FLOAT;
            k->mag = b;
            if (e == 0x7ffu) {
                if (m != 0u)
                    k->cls = K_OTHER; /* NaN equals nothing */
                return;
            }
            if (e == 0u && m == 0u) {
                k->cls = K_INT;
                k->mag = 0;
                return;
            }
            if (e >= 1023u && e < 1023u + 64u) { /* |x| in [1, 2^64): maybe an integer */
                int sh = (int)e - 1023; /* value = (1.m) * 2^sh */
                uint64_t sig = m | (UINT64_C(1) << 52), v;
                if (sh <= 52) {
                    if (sig & ((UINT64_C(1) << (52 - sh)) - 1u))
                        return; /* has a fraction */
                    v = sig >> (52 - sh);
                } else {
                    v = sig << (sh - 52);
                }
                if (!neg) {
                    k->cls = K_INT;
                    k->mag = v;
                } else {
                    k->cls = K_INT;
                    k->neg = 1;
                    k->mag = v - 1u;
                }
            } else if (neg && e == 1023u + 64u && m == 0u) { /* exactly -2^64 */
                k->cls = K_INT;
                k->neg = 1;
                k->mag = UINT64_MAX;
            }
        }
        return;
    default:
        return;
    }
}

static int key_equal(const keyval *a, const keyval *b)
{
    STEP();
    if (a->cls != b->cls || a->cls == K_OTHER)
        return 0;
    switch (a->cls) {
    case K_INT:
        return a->neg == b->neg && a->mag == b->mag;
    case K_FLOAT:
        return a->mag == b->mag;
    case K_NONE:
        return 1;
    default:
#ifdef FERHAL_COUNT_STEPS
        if (a->n == b->n)
            ferhal_steps += a->n / 8u; /* memcmp: about one step per 8 bytes */
#endif
        return a->n == b->n && (a->n == 0u || memcmp(a->s, b->s, a->n) == 0);
    }
}

/* Skip the rest of an item whose head was read at depth 1 (a value or key of the message map):
 * its contents are scalars (deeper containers are rejected). With check set, a map's pair count
 * is bounded (FERHAL_MAX_NESTED_PAIRS) and its keys must be distinct: at most 32 * 31 / 2 key
 * comparisons, each re-reading two scalar heads, so the work stays linear in the input. */
static NOINLINE int skip_contents(reader *r, const item *it, int depth, int check)
{
    uint64_t i, j, count;
    item sub;
    int rc;
    if (it->major != 4u && it->major != 5u)
        return FERHAL_OK;
    if (depth != 1)
        return FERHAL_E_ARG; /* only the message map's keys and values are skipped this way */
    if (it->major == 5u && check && it->val > FERHAL_MAX_NESTED_PAIRS)
        return FERHAL_E_TOO_MANY_UNKNOWN;
    count = it->major == 5u ? 2u * it->val : it->val;
    if (it->major == 4u || !check) {
        for (i = 0; i < count; i++) {
            rc = read_head(r, &sub, depth + 1);
            if (rc)
                return rc;
        }
        return FERHAL_OK;
    }
    {
        size_t first = r->pos;
        for (i = 0; i < it->val; i++) {
            keyval k, k2;
            size_t kpos = r->pos;
            rc = read_head(r, &sub, depth + 1); /* key */
            if (rc)
                return rc;
            key_of(r, &sub, &k);
            if (k.cls != K_OTHER && i > 0) {
                /* compare with the keys before it; all are scalars, so re-reading is cheap */
                reader r2;
                r2.p = r->p;
                r2.pos = first;
                r2.end = kpos;
                r2.trusted = 1;
                for (j = 0; j < i; j++) {
                    item ks, vs;
                    if (read_head(&r2, &ks, depth + 1) || read_head(&r2, &vs, depth + 1))
                        return FERHAL_E_MALFORMED; /* cannot happen: already read once */
                    key_of(&r2, &ks, &k2);
                    if (key_equal(&k, &k2))
                        return FERHAL_E_DUPLICATE_KEY;
                }
            }
            rc = read_head(r, &sub, depth + 1); /* value */
            if (rc)
                return rc;
        }
    }
    return FERHAL_OK;
}

/* ====================================================================== decoding */

#define NKNOWN 32


/* Read one uint from a value head. */
static NOINLINE int get_uint(const reader *r, size_t pos, uint64_t *v)
{
    reader c;
    item it;
    c.p = r->p;
    c.pos = pos;
    c.end = r->end;
    c.trusted = 1;
    if (read_head(&c, &it, 1) || it.major != 0u)
        return FERHAL_E_WRONG_TYPE;
    *v = it.val;
    return FERHAL_OK;
}

/* Read a real value at pos as a binary16 (rounded from single or double), range-checked
 * on the unrounded value. */
static int half_of_item(const item *it, uint16_t *h, int is_signed)
{
    uint64_t b;
    uint64_t mag;
    if (it->major != 7u || it->ai < 25u || it->ai > 27u)
        return FERHAL_E_WRONG_TYPE;
    if (it->ai == 25u) { /* already a half (what encoders send): range-check its bits */
        uint16_t hb = (uint16_t)it->val, hmag = (uint16_t)(hb & 0x7fffu);
        if (hmag > 0x3c00u || ((hb >> 15) && hmag != 0u && !is_signed))
            return FERHAL_E_OUT_OF_RANGE; /* > 1.0, inf, NaN, or negative where it may not be */
        *h = hb;
        return FERHAL_OK;
    }
    b = f64_bits_of(it);
    mag = b & ~(UINT64_C(1) << 63);
    if (mag > UINT64_C(0x3ff0000000000000)) /* > 1.0, inf, NaN */
        return FERHAL_E_OUT_OF_RANGE;
    if ((b >> 63) && mag != 0u && !is_signed)
        return FERHAL_E_OUT_OF_RANGE;
    *h = half_from_f64_bits(b);
    return FERHAL_OK;
}

typedef struct {
    uint8_t key;
    uint8_t kind;
    uint8_t wt; /* wire type */
    uint8_t required;
} field;

/* WT_TA, WT_MC: what a robot shows (keys 19 and 24, docs/PROTOCOL.md section 1); checked, not stored */
enum { WT_U, WT_F, WT_FS, WT_T, WT_B, WT_U8, WT_F8, WT_U4, WT_TA, WT_MC };

static const field FIELDS[] = {
    {1, 0, WT_U, 1}, {2, 0, WT_U, 1}, {3, 0, WT_T, 1},
    {10, 1, WT_U, 1}, {11, 1, WT_F, 0}, {12, 1, WT_U8, 0}, {13, 1, WT_F8, 0}, {14, 1, WT_FS, 0},
    {15, 1, WT_F, 0}, {16, 1, WT_U4, 0}, {17, 1, WT_U, 0}, {18, 1, WT_U, 0},
    {20, 2, WT_U, 1}, {21, 2, WT_U, 1}, {22, 2, WT_U, 1}, {23, 2, WT_B, 1},
    {30, 3, WT_U, 1}, {31, 3, WT_T, 0},
    /* what a robot shows (expressions): after the others, so FIELD_AT's older indices stay */
    {19, 1, WT_TA, 0}, {24, 1, WT_MC, 0}, {25, 1, WT_U, 0},
};
#define NFIELDS (sizeof FIELDS / sizeof FIELDS[0])

/* The required keys of each kind as bits (FIELDS' required column): kind, seq, stamp, source and
 * category; the four frame keys; state. */
#define REQ_COMMON ((1ul << 0) | (1ul << 1) | (1ul << 2) | (1ul << 3))
static const uint32_t REQUIRED[4] = {
    0, REQ_COMMON | (1ul << 10), REQ_COMMON | (1ul << 20) | (1ul << 21) | (1ul << 22) | (1ul << 23),
    REQ_COMMON | (1ul << 30),
};

/* FIELDS' index + 1 for each key below NKNOWN (0: not a field), so lookups take no search. */
static const uint8_t FIELD_AT[NKNOWN] = {
    0, 1, 2, 3, 0, 0, 0, 0, 0, 0, 4, 5, 6, 7, 8, 9, 10, 11, 12, 19, 13, 14, 15, 16, 20, 21, 0, 0, 0, 0, 17, 18,
};

static const field *field_for(unsigned key, unsigned kind)
{
    const field *f;
    if (key >= NKNOWN || !FIELD_AT[key])
        return NULL;
    f = &FIELDS[FIELD_AT[key] - 1u];
    return (f->kind == 0u || f->kind == kind) ? f : NULL;
}

/* A key this decoder knows for some kind (0, the common keys and every kind's own). */
static int known_key(uint64_t key)
{
    return key == 0u || (key < NKNOWN && FIELD_AT[key] != 0u);
}

/* Check the CBOR type of a known key's value (what the value is, not its range). */
static NOINLINE int check_wire(const reader *r, size_t pos, uint8_t wt)
{
    reader c;
    item it, el;
    uint64_t i, want;
    c.p = r->p;
    c.pos = pos;
    c.end = r->end;
    c.trusted = 1;
    if (read_head(&c, &it, 1))
        return FERHAL_E_MALFORMED; /* cannot happen: already parsed */
    switch (wt) {
    case WT_U:
        return it.major == 0u ? FERHAL_OK : FERHAL_E_WRONG_TYPE;
    case WT_F:
    case WT_FS:
        return (it.major == 7u && it.ai >= 25u && it.ai <= 27u) ? FERHAL_OK : FERHAL_E_WRONG_TYPE;
    case WT_T:
        return it.major == 3u ? FERHAL_OK : FERHAL_E_WRONG_TYPE;
    case WT_B:
        return it.major == 2u ? FERHAL_OK : FERHAL_E_WRONG_TYPE;
    case WT_TA: /* commands: 1..16 text strings of 1..64 bytes */
    case WT_MC: /* colours: 1..16 pairs, a group name of 1..32 bytes -> 0x00RRGGBB */
        if (it.major != (wt == WT_TA ? 4u : 5u))
            return FERHAL_E_WRONG_TYPE;
        for (i = 0; i < it.val; i++) {
            if (read_head(&c, &el, 2))
                return FERHAL_E_MALFORMED;
            if (el.major != 3u)
                return FERHAL_E_WRONG_TYPE;
            if (el.val < 1u || el.val > (wt == WT_TA ? 64u : 32u))
                return FERHAL_E_OUT_OF_RANGE;
            if (wt == WT_MC) {
                if (read_head(&c, &el, 2))
                    return FERHAL_E_MALFORMED;
                if (el.major != 0u)
                    return FERHAL_E_WRONG_TYPE;
                if (el.val > 0xFFFFFFu)
                    return FERHAL_E_OUT_OF_RANGE;
            }
        }
        return (it.val < 1u || it.val > 16u) ? FERHAL_E_OUT_OF_RANGE : FERHAL_OK;
    default:
        want = wt == WT_U4 ? 4u : 8u;
        if (it.major != 4u || it.val != want)
            return FERHAL_E_WRONG_TYPE;
        for (i = 0; i < want; i++) {
            if (read_head(&c, &el, 2))
                return FERHAL_E_MALFORMED;
            if (wt == WT_F8) {
                if (el.major != 7u || el.ai < 25u || el.ai > 27u)
                    return FERHAL_E_WRONG_TYPE;
            } else if (el.major != 0u) {
                return FERHAL_E_WRONG_TYPE;
            }
        }
        return FERHAL_OK;
    }
}

static int source_ok(const uint8_t *s, size_t n)
{
    size_t i;
    if (n < 1u || n > FERHAL_MAX_SOURCE)
        return 0;
    for (i = 0; i < n; i++) {
        uint8_t c = s[i];
        if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '.' || c == '-'))
            return 0;
    }
    return 1;
}

#ifndef FERHAL_NO_FRAMES
static const uint8_t CHANNELS[5] = {0, 0, 3, 3, 1};
#endif

/* x in [lo, 1] before rounding; NaN is out. On the bits, so a soft-float target needs no float
 * comparison routines: |x| <= 1.0 is magnitude bits <= 0x3f800000, and -0.0 counts as 0. */
static int real_ok(float x, int is_signed)
{
    uint32_t b, mag;
    memcpy(&b, &x, 4);
    mag = b & 0x7fffffffu;
    return mag <= 0x3f800000u && (is_signed || !(b >> 31) || mag == 0u);
}

/* Range checks shared by encoder and decoder, in the reference's order. */
static int check_message(const ferhal_message *m)
{
    unsigned i;
    if (m->source == NULL && m->source_len)
        return FERHAL_E_ARG;
    if (!m->source || !source_ok((const uint8_t *)m->source, m->source_len))
        return FERHAL_E_OUT_OF_RANGE;
    switch (m->kind) {
    case FERHAL_KIND_EXPRESSION: {
        const ferhal_expression *e = &m->u.expr;
        if (e->category > 7u)
            return FERHAL_E_OUT_OF_RANGE;
        if ((e->present & FERHAL_HAS_CONFIDENCE) && !real_ok(e->confidence, 0))
            return FERHAL_E_OUT_OF_RANGE;
        if (e->present & FERHAL_HAS_SCORES)
            for (i = 0; i < 8u; i++)
                if (!real_ok(e->scores[i], 0))
                    return FERHAL_E_OUT_OF_RANGE;
        if ((e->present & FERHAL_HAS_VALENCE) && !real_ok(e->valence, 1))
            return FERHAL_E_OUT_OF_RANGE;
        if ((e->present & FERHAL_HAS_AROUSAL) && !real_ok(e->arousal, 0))
            return FERHAL_E_OUT_OF_RANGE;
        if ((e->present & FERHAL_HAS_RAW) && e->raw > 7u)
            return FERHAL_E_OUT_OF_RANGE;
        return FERHAL_OK;
    }
    case FERHAL_KIND_FRAME: {
#ifdef FERHAL_NO_FRAMES
        return FERHAL_E_UNSUPPORTED;
#else
        const ferhal_frame *f = &m->u.frame;
        if (f->width < 1u || f->width > FERHAL_MAX_DIMENSION || f->height < 1u || f->height > FERHAL_MAX_DIMENSION
            || f->encoding > 4u)
            return FERHAL_E_OUT_OF_RANGE;
        if (f->data == NULL && f->data_len)
            return FERHAL_E_ARG;
        if (CHANNELS[f->encoding]) {
            if ((uint64_t)f->data_len != (uint64_t)f->width * f->height * CHANNELS[f->encoding])
                return FERHAL_E_BAD_RAW_SIZE;
        } else if (f->data_len == 0u) {
            return FERHAL_E_BAD_RAW_SIZE;
        }
        return FERHAL_OK;
#endif
    }
    case FERHAL_KIND_STATUS: {
        const ferhal_status *s = &m->u.status;
        if (s->state > 2u)
            return FERHAL_E_OUT_OF_RANGE;
        if (s->has_detail) {
            if (s->detail == NULL && s->detail_len)
                return FERHAL_E_ARG;
            if (s->detail_len > FERHAL_MAX_DETAIL)
                return FERHAL_E_OUT_OF_RANGE;
            if (s->detail_len && !utf8_valid((const uint8_t *)s->detail, s->detail_len))
                return FERHAL_E_BAD_UTF8;
        }
        return FERHAL_OK;
    }
    default:
        return FERHAL_E_OUT_OF_RANGE;
    }
}

/* Zero *m field by field: a small target's size-optimised memset goes byte by byte, and this is
 * on the path of every decode. */
static void clear_message(ferhal_message *m)
{
    unsigned i;
    m->seq = 0;
    m->stamp = 0;
    m->u.expr.category = 0;
    m->u.expr.raw = 0;
    m->u.expr.present = 0;
    m->u.expr.confidence = 0.0f;
    m->u.expr.valence = 0.0f;
    m->u.expr.arousal = 0.0f;
    for (i = 0; i < 8u; i++) {
        m->u.expr.scores[i] = 0.0f;
        m->u.expr.votes[i] = 0;
    }
    for (i = 0; i < 4u; i++)
        m->u.expr.face[i] = 0;
    m->u.expr.frame = 0;
}

int ferhal_decode(const uint8_t *buf, size_t len, ferhal_message *m)
{
    reader r;
    item top, it;
    size_t valpos[NKNOWN]; /* offset of each key's value below NKNOWN, where its bit in seen is set */
    uint32_t seen = 0;
    size_t bigpos[FERHAL_MAX_UNKNOWN_KEYS]; /* offsets of the keys >= NKNOWN seen so far */
    uint64_t i, npairs, kind;
    size_t first;
    int rc;
    unsigned k, nunknown = 0, nbig = 0, early_kind = 0;
    uint64_t key;
    size_t vpos;
    int wire_err = 0;

    if (m == NULL || (buf == NULL && len))
        return FERHAL_E_ARG;
    if (len == 0u)
        return FERHAL_E_NOT_A_MAP;
    if ((buf[0] >> 5) == 6u)
        return FERHAL_E_TAG;
    if ((buf[0] >> 5) != 5u)
        return FERHAL_E_NOT_A_MAP;
    r.p = buf;
    r.pos = 0;
    r.end = len;
    r.trusted = 0;
    rc = read_head(&r, &top, 0);
    if (rc)
        return rc;
    npairs = top.val;

    /* pass 1: well-formedness, duplicate keys, where the known keys are. Keys below NKNOWN are
     * checked against valpos; the (at most FERHAL_MAX_UNKNOWN_KEYS) keys from NKNOWN up against
     * the offsets in bigpos, so the pass is linear in the input. */
    first = r.pos;
    for (i = 0; i < npairs; i++) {
        size_t kpos = r.pos;
        rc = read_head(&r, &it, 1);
        if (rc == FERHAL_OK && (it.major == 4u || it.major == 5u))
            rc = skip_contents(&r, &it, 1, 1);
        if (rc)
            return rc;
        if (it.major != 0u)
            return FERHAL_E_WRONG_TYPE; /* keys are unsigned integers; as in the Python codec, a
                                           bool, float or text key is refused where it stands */
        if (!known_key(it.val) && ++nunknown > FERHAL_MAX_UNKNOWN_KEYS)
            return FERHAL_E_TOO_MANY_UNKNOWN;
        if (it.val < NKNOWN) {
            if (seen & ((uint32_t)1 << it.val))
                return FERHAL_E_DUPLICATE_KEY;
            seen |= (uint32_t)1 << it.val;
            valpos[it.val] = r.pos;
        } else {
            for (k = 0; k < nbig; k++) {
                uint64_t other = 0;
                STEP();
                (void)get_uint(&r, bigpos[k], &other);
                if (other == it.val)
                    return FERHAL_E_DUPLICATE_KEY;
            }
            bigpos[nbig++] = kpos; /* nbig <= nunknown <= FERHAL_MAX_UNKNOWN_KEYS */
        }
        key = it.val;
        vpos = r.pos;
        rc = read_head(&r, &it, 1);
        if (rc == FERHAL_OK && (it.major == 4u || it.major == 5u))
            rc = skip_contents(&r, &it, 1, 1);
        if (rc)
            return rc;
        /* messages start with key 0 (deterministic encoders sort keys): then the kind is known
         * from the first pair and value types are checked here, the first error in wire order
         * kept for after the checks that come before it (the Python codec's order) */
        if (i == 0u && key == 0u && it.major == 0u && it.val >= 1u && it.val <= 3u)
            early_kind = (unsigned)it.val;
        else if (early_kind && !wire_err && key < NKNOWN) {
            const field *f = field_for((unsigned)key, early_kind);
            if (f)
                wire_err = check_wire(&r, vpos, f->wt);
        }
    }
    if (r.pos != r.end)
        return FERHAL_E_TRAILING;

    /* kind and required keys */
    if (!(seen & 1u))
        return FERHAL_E_MISSING_KEY;
    if (get_uint(&r, valpos[0], &kind))
        return FERHAL_E_WRONG_TYPE;
    if (kind < 1u || kind > 3u)
        return FERHAL_E_OUT_OF_RANGE;
#ifdef FERHAL_NO_FRAMES
    if (kind == FERHAL_KIND_FRAME)
        return FERHAL_E_UNSUPPORTED;
#endif
    if ((seen & REQUIRED[kind]) != REQUIRED[kind])
        return FERHAL_E_MISSING_KEY;

    /* pass 2, in wire order: key types and the CBOR types of known keys (done in pass 1 already
     * when the message starts with its kind) */
    if (early_kind) {
        if (wire_err)
            return wire_err;
        npairs = 0;
    }
    r.pos = first;
    r.trusted = 1;
    for (i = 0; i < npairs; i++) {
        rc = read_head(&r, &it, 1);
        if (rc == FERHAL_OK)
            rc = skip_contents(&r, &it, 1, 0);
        if (rc)
            return rc;
        if (it.major != 0u)
            return FERHAL_E_WRONG_TYPE;
        if (it.val < NKNOWN) {
            const field *f = field_for((unsigned)it.val, (unsigned)kind);
            if (f) {
                rc = check_wire(&r, r.pos, f->wt);
                if (rc)
                    return rc;
            }
        }
        rc = read_head(&r, &it, 1);
        if (rc == FERHAL_OK)
            rc = skip_contents(&r, &it, 1, 0);
        if (rc)
            return rc;
    }

    /* fill the message (types are known to be right now) */
    clear_message(m);
    m->kind = (uint8_t)kind;
    {
        uint64_t v = 0;
        reader c;
        c.p = buf;
        c.end = len;
        c.trusted = 1;
        c.pos = valpos[3];
        (void)read_head(&c, &it, 1);
        m->source = (const char *)(buf + it.payload);
        m->source_len = (size_t)it.val;
        if (!source_ok(buf + it.payload, m->source_len))
            return FERHAL_E_OUT_OF_RANGE;
        (void)get_uint(&r, valpos[1], &v);
        if (v > UINT32_MAX)
            return FERHAL_E_OUT_OF_RANGE;
        m->seq = (uint32_t)v;
        (void)get_uint(&r, valpos[2], &m->stamp);

        if (kind == FERHAL_KIND_EXPRESSION) {
            ferhal_expression *e = &m->u.expr;
            uint16_t h;
            (void)get_uint(&r, valpos[10], &v);
            if (v > 7u)
                return FERHAL_E_OUT_OF_RANGE;
            e->category = (uint8_t)v;
            if (seen & ((uint32_t)1 << 11)) {
                c.pos = valpos[11];
                (void)read_head(&c, &it, 1);
                if ((rc = half_of_item(&it, &h, 0)) != 0)
                    return rc;
                e->confidence = ferhal_half_to_float(h);
                e->present |= FERHAL_HAS_CONFIDENCE;
            }
            if (seen & ((uint32_t)1 << 12)) {
                c.pos = valpos[12];
                (void)read_head(&c, &it, 1);
                for (k = 0; k < 8u; k++) {
                    (void)read_head(&c, &it, 2);
                    e->votes[k] = it.val;
                }
                e->present |= FERHAL_HAS_VOTES;
            }
            if (seen & ((uint32_t)1 << 13)) {
                c.pos = valpos[13];
                (void)read_head(&c, &it, 1);
                for (k = 0; k < 8u; k++) {
                    (void)read_head(&c, &it, 2);
                    if ((rc = half_of_item(&it, &h, 0)) != 0)
                        return rc;
                    e->scores[k] = ferhal_half_to_float(h);
                }
                e->present |= FERHAL_HAS_SCORES;
            }
            if (seen & ((uint32_t)1 << 14)) {
                c.pos = valpos[14];
                (void)read_head(&c, &it, 1);
                if ((rc = half_of_item(&it, &h, 1)) != 0)
                    return rc;
                e->valence = ferhal_half_to_float(h);
                e->present |= FERHAL_HAS_VALENCE;
            }
            if (seen & ((uint32_t)1 << 15)) {
                c.pos = valpos[15];
                (void)read_head(&c, &it, 1);
                if ((rc = half_of_item(&it, &h, 0)) != 0)
                    return rc;
                e->arousal = ferhal_half_to_float(h);
                e->present |= FERHAL_HAS_AROUSAL;
            }
            if (seen & ((uint32_t)1 << 16)) {
                c.pos = valpos[16];
                (void)read_head(&c, &it, 1);
                for (k = 0; k < 4u; k++) {
                    (void)read_head(&c, &it, 2);
                    e->face[k] = it.val;
                }
                e->present |= FERHAL_HAS_FACE;
            }
            if (seen & ((uint32_t)1 << 17)) {
                (void)get_uint(&r, valpos[17], &e->frame);
                e->present |= FERHAL_HAS_FRAME;
            }
            if (seen & ((uint32_t)1 << 18)) {
                (void)get_uint(&r, valpos[18], &v);
                if (v > 7u)
                    return FERHAL_E_OUT_OF_RANGE;
                e->raw = (uint8_t)v;
                e->present |= FERHAL_HAS_RAW;
            }
#ifndef FERHAL_NO_FRAMES
        } else if (kind == FERHAL_KIND_FRAME) {
            ferhal_frame *f = &m->u.frame;
            uint64_t w = 0, hgt = 0, enc = 0;
            (void)get_uint(&r, valpos[20], &w);
            if (w < 1u || w > FERHAL_MAX_DIMENSION)
                return FERHAL_E_OUT_OF_RANGE;
            (void)get_uint(&r, valpos[21], &hgt);
            if (hgt < 1u || hgt > FERHAL_MAX_DIMENSION)
                return FERHAL_E_OUT_OF_RANGE;
            (void)get_uint(&r, valpos[22], &enc);
            if (enc > 4u)
                return FERHAL_E_OUT_OF_RANGE;
            f->width = (uint16_t)w;
            f->height = (uint16_t)hgt;
            f->encoding = (uint8_t)enc;
            c.pos = valpos[23];
            (void)read_head(&c, &it, 1);
            f->data = buf + it.payload;
            f->data_len = (size_t)it.val;
#endif
        } else {
            ferhal_status *s = &m->u.status;
            s->has_detail = 0;
            s->detail = NULL;
            s->detail_len = 0;
            (void)get_uint(&r, valpos[30], &v);
            if (v > 2u)
                return FERHAL_E_OUT_OF_RANGE;
            s->state = (uint8_t)v;
            if (seen & ((uint32_t)1 << 31)) {
                c.pos = valpos[31];
                (void)read_head(&c, &it, 1);
                s->has_detail = 1;
                s->detail = (const char *)(buf + it.payload);
                s->detail_len = (size_t)it.val;
            }
        }
    }
    /* an expression's fields were all range-checked as they were filled in */
    return kind == FERHAL_KIND_EXPRESSION ? FERHAL_OK : check_message(m);
}

/* ====================================================================== encoding */

typedef struct {
    uint8_t *out;
    size_t cap;
    size_t pos; /* SIZE_MAX once the size no longer fits in a size_t */
} writer;

static void put(writer *w, const void *src, size_t n)
{
    if (n > SIZE_MAX - w->pos) { /* a frame's data_len near SIZE_MAX: saturate, never wrap */
        w->pos = SIZE_MAX;
        return;
    }
    if (w->out && w->pos <= w->cap && n <= w->cap - w->pos && n) {
        if (n <= 9u) { /* heads and halves: a call to memcpy costs more than the copy */
            const uint8_t *b = (const uint8_t *)src;
            uint8_t *o = w->out + w->pos;
            size_t i;
            for (i = 0; i < n; i++)
                o[i] = b[i];
        } else {
            memcpy(w->out + w->pos, src, n);
        }
    }
    w->pos += n;
}

static void put_head(writer *w, unsigned major, uint64_t v)
{
    uint8_t b[9];
    size_t n, i;
    if (v < 24u) {
        b[0] = (uint8_t)((major << 5) | (unsigned)v);
        n = 1;
    } else {
        unsigned ai;
        if (v <= 0xffu) {
            ai = 24;
            n = 1;
        } else if (v <= 0xffffu) {
            ai = 25;
            n = 2;
        } else if (v <= 0xffffffffu) {
            ai = 26;
            n = 4;
        } else {
            ai = 27;
            n = 8;
        }
        b[0] = (uint8_t)((major << 5) | ai);
        for (i = 0; i < n; i++)
            b[1 + i] = (uint8_t)(v >> (8u * (n - 1u - i)));
        n++;
    }
    put(w, b, n);
}

static void put_half(writer *w, float x)
{
    uint16_t h = ferhal_half_from_float(x);
    uint8_t b[3];
    b[0] = 0xf9;
    b[1] = (uint8_t)(h >> 8);
    b[2] = (uint8_t)h;
    put(w, b, 3);
}

static void put_kv_uint(writer *w, unsigned key, uint64_t v)
{
    put_head(w, 0, key);
    put_head(w, 0, v);
}

int ferhal_encode(const ferhal_message *m, uint8_t *out, size_t cap, size_t *out_len)
{
    writer w;
    unsigned n = 4, i;
    int rc;
    if (m == NULL)
        return FERHAL_E_ARG;
    rc = check_message(m);
    if (rc)
        return rc;
    w.out = out;
    w.cap = out ? cap : 0u;
    w.pos = 0;
    if (m->kind == FERHAL_KIND_EXPRESSION) {
        uint16_t p = m->u.expr.present;
        n += 1;
        for (i = 0; i < 8u; i++)
            n += (p >> i) & 1u;
    } else if (m->kind == FERHAL_KIND_FRAME) {
        n += 4;
    } else {
        n += 1u + (m->u.status.has_detail ? 1u : 0u);
    }
    put_head(&w, 5, n);
    put_kv_uint(&w, 0, m->kind);
    put_kv_uint(&w, 1, m->seq);
    put_kv_uint(&w, 2, m->stamp);
    put_head(&w, 0, 3);
    put_head(&w, 3, m->source_len);
    put(&w, m->source, m->source_len);
    if (m->kind == FERHAL_KIND_EXPRESSION) {
        const ferhal_expression *e = &m->u.expr;
        put_kv_uint(&w, 10, e->category);
        if (e->present & FERHAL_HAS_CONFIDENCE) {
            put_head(&w, 0, 11);
            put_half(&w, e->confidence);
        }
        if (e->present & FERHAL_HAS_VOTES) {
            put_head(&w, 0, 12);
            put_head(&w, 4, 8);
            for (i = 0; i < 8u; i++)
                put_head(&w, 0, e->votes[i]);
        }
        if (e->present & FERHAL_HAS_SCORES) {
            put_head(&w, 0, 13);
            put_head(&w, 4, 8);
            for (i = 0; i < 8u; i++)
                put_half(&w, e->scores[i]);
        }
        if (e->present & FERHAL_HAS_VALENCE) {
            put_head(&w, 0, 14);
            put_half(&w, e->valence);
        }
        if (e->present & FERHAL_HAS_AROUSAL) {
            put_head(&w, 0, 15);
            put_half(&w, e->arousal);
        }
        if (e->present & FERHAL_HAS_FACE) {
            put_head(&w, 0, 16);
            put_head(&w, 4, 4);
            for (i = 0; i < 4u; i++)
                put_head(&w, 0, e->face[i]);
        }
        if (e->present & FERHAL_HAS_FRAME)
            put_kv_uint(&w, 17, e->frame);
        if (e->present & FERHAL_HAS_RAW)
            put_kv_uint(&w, 18, e->raw);
#ifndef FERHAL_NO_FRAMES
    } else if (m->kind == FERHAL_KIND_FRAME) {
        const ferhal_frame *f = &m->u.frame;
        put_kv_uint(&w, 20, f->width);
        put_kv_uint(&w, 21, f->height);
        put_kv_uint(&w, 22, f->encoding);
        put_head(&w, 0, 23);
        put_head(&w, 2, f->data_len);
        put(&w, f->data, f->data_len);
#endif
    } else {
        const ferhal_status *s = &m->u.status;
        put_kv_uint(&w, 30, s->state);
        if (s->has_detail) {
            put_head(&w, 0, 31);
            put_head(&w, 3, s->detail_len);
            put(&w, s->detail, s->detail_len);
        }
    }
    if (out_len)
        *out_len = w.pos;
    if (w.pos == SIZE_MAX)
        return FERHAL_E_BUFFER; /* no buffer can hold it */
    if (out == NULL || w.pos > cap)
        return out == NULL ? FERHAL_OK : FERHAL_E_BUFFER;
    return FERHAL_OK;
}

void ferhal_message_init(ferhal_message *m, int kind)
{
    if (m == NULL)
        return;
    memset(m, 0, sizeof *m);
    m->kind = (uint8_t)kind;
}

const char *ferhal_strerror(int code)
{
    static const char *const names[] = {
        "ok", "not-a-map", "truncated", "trailing-bytes", "indefinite-length", "tag", "missing-key",
        "out-of-range", "wrong-type", "bad-utf8", "duplicate-key", "too-deep", "bad-raw-size", "malformed",
        "buffer-too-small", "bad-argument", "cobs", "crc", "short", "size", "too-many-unknown-keys",
        "unsupported-kind",
    };
    if (code > 0 || -code >= (int)(sizeof names / sizeof names[0]))
        return "unknown";
    return names[-code];
}

/* ====================================================================== framing */

/* CRC of the 16 values of a nibble shifted through the polynomial: 32 bytes of table, two lookups
 * per byte (a middle ground between bit-by-bit and a 512-byte table). */
static const uint16_t CRC_NIBBLE[16] = {
    0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50a5u, 0x60c6u, 0x70e7u,
    0x8108u, 0x9129u, 0xa14au, 0xb16bu, 0xc18cu, 0xd1adu, 0xe1ceu, 0xf1efu,
};

uint16_t ferhal_crc16(const uint8_t *data, size_t len, uint16_t crc)
{
    size_t i;
    for (i = 0; i < len; i++) {
        crc = (uint16_t)(((unsigned)crc << 4) ^ CRC_NIBBLE[((unsigned)crc >> 12) ^ (data[i] >> 4)]);
        crc = (uint16_t)(((unsigned)crc << 4) ^ CRC_NIBBLE[((unsigned)crc >> 12) ^ (data[i] & 0x0fu)]);
    }
    return crc;
}

/* COBS-encode msg[0..len) followed by the two CRC bytes into out. out may overlap msg if
 * out + FERHAL_FRAME_BOUND(len) - len <= msg (the writer never overtakes the reader). */
static int cobs_frame(const uint8_t *msg, size_t len, uint8_t *out, size_t cap, size_t *out_len)
{
    uint16_t crc;
    uint8_t tail[2];
    size_t i, w, code_pos, need = FERHAL_FRAME_BOUND(len);
    uint8_t code = 1;
    if (len > FERHAL_FRAME_MAX_MSG || cap < need) {
        if (out_len)
            *out_len = need;
        return FERHAL_E_BUFFER;
    }
    crc = ferhal_crc16(msg, len, 0xFFFFu);
    tail[0] = (uint8_t)(crc >> 8);
    tail[1] = (uint8_t)crc;
    code_pos = 0;
    w = 1;
    for (i = 0; i < len + 2u; i++) {
        uint8_t b = i < len ? msg[i] : tail[i - len];
        if (b == 0u) {
            out[code_pos] = code;
            code_pos = w++;
            code = 1;
        } else {
            out[w++] = b;
            if (++code == 0xffu) {
                out[code_pos] = code;
                code_pos = w++;
                code = 1;
            }
        }
    }
    out[code_pos] = code;
    out[w++] = 0;
    if (out_len)
        *out_len = w;
    return FERHAL_OK;
}

int ferhal_frame_bytes(const uint8_t *msg, size_t len, uint8_t *out, size_t cap, size_t *out_len)
{
    if (out == NULL || (msg == NULL && len))
        return FERHAL_E_ARG;
    return cobs_frame(msg, len, out, cap, out_len);
}

int ferhal_encode_framed(const ferhal_message *m, uint8_t *out, size_t cap, size_t *out_len)
{
    size_t n = 0, need;
    int rc;
    if (out == NULL)
        return FERHAL_E_ARG;
    rc = ferhal_encode(m, NULL, 0, &n);
    if (rc)
        return rc;
    need = FERHAL_FRAME_BOUND(n);
    if (n > FERHAL_FRAME_MAX_MSG || cap < need) {
        if (out_len)
            *out_len = need;
        return FERHAL_E_BUFFER;
    }
    /* encode at the end of out, then stuff forwards into the start of it */
    rc = ferhal_encode(m, out + cap - n, n, &n);
    if (rc)
        return rc;
    return cobs_frame(out + cap - n, n, out, cap, out_len);
}

int ferhal_deframer_init(ferhal_deframer *d, uint8_t *buf, size_t cap)
{
    if (d == NULL || buf == NULL || cap < 3u)
        return FERHAL_E_ARG;
    memset(d, 0, sizeof *d);
    d->buf = buf;
    d->cap = cap;
    return FERHAL_OK;
}

void ferhal_deframer_reset(ferhal_deframer *d)
{
    d->len = 0;
    d->group_left = 0;
    d->group_code = 0;
    d->overflow = 0;
    d->in_frame = 0;
}

static int drop(ferhal_deframer *d, int code)
{
    d->dropped++;
    d->last_error = code;
    switch (code) {
    case FERHAL_E_COBS: d->err_cobs++; break;
    case FERHAL_E_CRC: d->err_crc++; break;
    case FERHAL_E_SHORT: d->err_short++; break;
    case FERHAL_E_SIZE: d->err_size++; break;
    default: d->err_decode++; break;
    }
    return code;
}

static void append(ferhal_deframer *d, uint8_t b)
{
    if (d->len >= d->cap)
        d->overflow = 1;
    else
        d->buf[d->len++] = b;
}

int ferhal_deframer_push(ferhal_deframer *d, uint8_t byte, ferhal_message *m)
{
    if (byte != 0u) {
        d->in_frame = 1;
        if (d->overflow)
            return 0;
        if (d->group_left == 0u) { /* a code byte */
            if (d->group_code != 0u && d->group_code != 0xffu)
                append(d, 0);
            d->group_code = byte;
            d->group_left = (uint8_t)(byte - 1u);
        } else {
            append(d, byte);
            d->group_left--;
        }
        return 0;
    }
    /* the delimiter */
    {
        int bad = 0, rc;
        size_t len = d->len;
        if (!d->in_frame)
            return 0; /* idle fill between frames */
        if (d->overflow)
            bad = FERHAL_E_SIZE;
        else if (d->group_left != 0u)
            bad = FERHAL_E_COBS;
        else if (len < 3u)
            bad = FERHAL_E_SHORT;
        else if (ferhal_crc16(d->buf, len - 2u, 0xFFFFu) != (uint16_t)((d->buf[len - 2u] << 8) | d->buf[len - 1u]))
            bad = FERHAL_E_CRC;
        ferhal_deframer_reset(d);
        if (bad)
            return drop(d, bad);
        d->msg_len = len - 2u;
        if (m) {
            rc = ferhal_decode(d->buf, d->msg_len, m);
            if (rc)
                return drop(d, rc);
        }
        d->frames++;
        return 1;
    }
}

size_t ferhal_deframer_feed(ferhal_deframer *d, const uint8_t *data, size_t len, ferhal_message *m, int *got)
{
    size_t i;
    if (got)
        *got = 0;
    for (i = 0; i < len; i++) {
        if (ferhal_deframer_push(d, data[i], m) == 1) {
            if (got)
                *got = 1;
            return i + 1u;
        }
    }
    return len;
}
