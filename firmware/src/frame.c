/* frame.c: CRC-16/CCITT-FALSE and the byte-at-a-time frame decoder.
 *
 * Mirrors tenslab/drivers/codec.py fed one byte at a time (what a UART gives): a '$' starts
 * a frame (an unfinished one is "interrupted"), bytes outside frames are "garbage" reported
 * at their end of line (or every 511 bytes without one), a frame whose '*' is followed by
 * more than 4 bytes without an end of line is rejected at once ("checksum-format"), a frame
 * that reaches 512 bytes without an end of line is "too-long" and the rest of its line is
 * garbage (reported at its end of line, as codec.split does). test_firmware_native.py feeds
 * the same random stream to both decoders and compares every event. Nothing here allocates; every index is bounded by
 * FRAME_MAX.
 */
#include "frame.h"

#include "hal.h"

enum { ST_OUTSIDE = 0, ST_FRAME };

/* Four bits at a time from a 16-entry table (32 bytes): a quarter of the bitwise loop's work,
 * which on an AVR was ~1 ms of CRC per 190-byte reply. */
static const uint16_t crc_nibble[16] = {0x0000u, 0x1021u, 0x2042u, 0x3063u, 0x4084u, 0x50A5u, 0x60C6u, 0x70E7u,
                                        0x8108u, 0x9129u, 0xA14Au, 0xB16Bu, 0xC18Cu, 0xD1ADu, 0xE1CEu, 0xF1EFu};

uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    crc = (uint16_t)((crc << 4) ^ crc_nibble[((crc >> 12) ^ (byte >> 4)) & 0x0Fu]);
    crc = (uint16_t)((crc << 4) ^ crc_nibble[((crc >> 12) ^ byte) & 0x0Fu]);
    return crc;
}

uint16_t crc16_ccitt(const uint8_t *data, uint16_t n)
{
    uint16_t crc = 0xFFFFu;
    while (n--)
        crc = crc16_update(crc, *data++);
    return crc;
}

void frame_init(struct frame_dec *d)
{
    d->state = ST_OUTSIDE;
    d->len = 0;
    d->star = -1;
    d->gcount = 0;
    d->glen = 0;
}

static int hexval(char c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    return -1;
}

static uint8_t body_byte(uint8_t c) /* printable ASCII without '$' and '*' (space allowed) */
{
    return c >= 0x20 && c <= 0x7E && c != '$' && c != '*';
}

static void start_frame(struct frame_dec *d)
{
    d->state = ST_FRAME;
    d->len = 1; /* the '$' */
    d->star = -1;
}

static enum frame_event bad(struct frame *out, const char *reason)
{
    out->reason = reason;
    return FRAME_BAD;
}

/* The complete line (d->line[0..n), after '$', without its end of line): a frame or why not. */
static enum frame_event decode(struct frame_dec *d, struct frame *out)
{
    char *line = d->line;
    uint16_t n = (uint16_t)(d->len - 1), body_n, i, ntok = 0;
    int16_t star = -1;
    uint8_t checked;
    char *tok[2];
    uint32_t id = 0;

    for (i = n; i > 0; i--) /* the last '*' (codec.decode uses rfind) */
        if (line[i - 1] == '*') { star = (int16_t)(i - 1); break; }
    if (star < 0) {
        checked = 0;
        body_n = n;
    } else {
        uint16_t crc = 0;
        int v;
        checked = 1;
        body_n = (uint16_t)star;
        if (n - star - 1 != 4)
            return bad(out, HAL_PSTR("checksum-format"));
        for (i = 1; i <= 4; i++) {
            v = hexval(line[star + i]);
            if (v < 0) return bad(out, HAL_PSTR("checksum-format"));
            crc = (uint16_t)((crc << 4) | (uint16_t)v);
        }
        out->crc = crc;
    }
    for (i = 0; i < body_n; i++)
        if (!body_byte((uint8_t)line[i]))
            return bad(out, HAL_PSTR("charset"));
    if (checked) {
        if (crc16_ccitt((const uint8_t *)line, body_n) != out->crc)
            return bad(out, HAL_PSTR("crc"));
    } else {
        out->crc = crc16_ccitt((const uint8_t *)line, body_n);
    }
    /* tokens, in place: checked frames need single spaces; typed ones take runs of spaces */
    line[body_n] = '\0';
    out->argc = 0;
    i = 0;
    for (;;) {
        uint16_t start;
        if (!checked)
            while (i < body_n && line[i] == ' ') i++;
        if (!checked && i >= body_n) break;
        start = i;
        while (i < body_n && line[i] != ' ') i++;
        if (i == start) /* an empty token: leading, trailing or double space */
            return bad(out, HAL_PSTR("syntax"));
        if (ntok < 2) tok[ntok] = &line[start];
        else if (ntok - 2 < FRAME_ARGS) out->argv[ntok - 2] = &line[start];
        if (ntok < 0xFFFFu) ntok++;
        if (i >= body_n) break;
        line[i++] = '\0';
        if (checked && i >= body_n) /* a trailing space */
            return bad(out, HAL_PSTR("syntax"));
    }
    if (ntok < 2)
        return bad(out, HAL_PSTR("syntax"));
    /* id: 0 or [1-9][0-9]{0,4}, at most 65535 */
    {
        const char *p = tok[0];
        uint8_t digits = 0;
        if (p[0] == '0' && p[1] != '\0') return bad(out, HAL_PSTR("syntax"));
        for (; *p; p++) {
            if (*p < '0' || *p > '9' || ++digits > 5) return bad(out, HAL_PSTR("syntax"));
            id = id * 10u + (uint32_t)(*p - '0');
        }
        if (id > 65535u) return bad(out, HAL_PSTR("syntax"));
    }
    /* verb: [A-Z][A-Z0-9]{0,7}; a typed one may be lower case */
    {
        char *p = tok[1];
        uint8_t k = 0;
        for (; *p; p++, k++) {
            if (!checked && *p >= 'a' && *p <= 'z') *p = (char)(*p - 'a' + 'A');
            if (k >= 8) return bad(out, HAL_PSTR("syntax"));
            if (!((*p >= 'A' && *p <= 'Z') || (k > 0 && *p >= '0' && *p <= '9')))
                return bad(out, HAL_PSTR("syntax"));
        }
    }
    out->id = (uint16_t)id;
    out->checked = checked;
    out->verb = tok[1];
    out->argc = (uint16_t)(ntok - 2);
    return FRAME_OK;
}

enum frame_event frame_push(struct frame_dec *d, uint8_t c, struct frame *out)
{
    uint8_t eol = (c == '\n' || c == '\r');

    switch (d->state) {
    case ST_FRAME:
        if (c == '$') {
            start_frame(d);
            return bad(out, HAL_PSTR("interrupted"));
        }
        if (eol) {
            d->state = ST_OUTSIDE;
            d->glen = 0;
            return decode(d, out);
        }
        if (d->star >= 0 && d->len - 1 - d->star == 5) {
            /* 4 bytes after '*' and still no end of line: its end of line was damaged.
             * This byte goes with it; what follows is outside any frame. */
            d->state = ST_OUTSIDE;
            d->gcount = 0;
            d->glen = 0;
            return bad(out, HAL_PSTR("checksum-format"));
        }
        if (d->len + 1 >= FRAME_MAX) { /* this byte makes 512 without an end of line */
            d->state = ST_OUTSIDE; /* as codec.split: the rest of the line is garbage */
            d->gcount = 0;
            d->glen = 0;
            return bad(out, HAL_PSTR("too-long"));
        }
        if (c == '*' && d->star < 0) d->star = (int16_t)(d->len - 1);
        d->line[d->len - 1] = (char)c;
        d->len++;
        return FRAME_NONE;
    default: /* outside a frame */
        if (c == '$') {
            uint16_t g = d->gcount;
            d->gcount = 0;
            start_frame(d);
            return g ? bad(out, HAL_PSTR("garbage")) : FRAME_NONE;
        }
        if (eol) {
            uint16_t g = d->gcount;
            d->gcount = 0;
            d->glen = 0;
            return g ? bad(out, HAL_PSTR("garbage")) : FRAME_NONE;
        }
        d->gcount++;
        if (++d->glen + 1 > FRAME_MAX) { /* too long to be a line: report it now */
            d->gcount = 0;
            d->glen = 0;
            return bad(out, HAL_PSTR("garbage"));
        }
        return FRAME_NONE;
    }
}
