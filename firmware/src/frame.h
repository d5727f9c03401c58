/* frame.h: the frame decoder of wire protocol v1 (docs/protocol.md "Frames"), byte at a time. */
#ifndef TENSLAB_FRAME_H
#define TENSLAB_FRAME_H

#include <stdint.h>

#define FRAME_MAX 512 /* bytes from '$' to the end of line inclusive (protocol maxlen) */
/* Tokens kept per frame: SETALL's 48 values + id + verb, and 2 to spare. A frame may carry
 * more words (ESTOP's ignored extra words are counted in argc), only the first FRAME_ARGS
 * are addressable; every verb that reads arguments needs at most 48. */
#define FRAME_ARGS 50

enum frame_event { FRAME_NONE = 0, FRAME_OK, FRAME_BAD };

struct frame {
    uint16_t id;
    uint16_t crc;       /* the body's CRC (the frame's checksum when checked) */
    uint8_t checked;    /* 0: accepted without "*CRC" (a person typing) */
    const char *verb;   /* NUL-terminated, upper case, 1-8 chars */
    uint16_t argc;      /* words after the verb (may exceed FRAME_ARGS) */
    const char *argv[FRAME_ARGS];
    const char *reason; /* FRAME_BAD: crc no-checksum charset checksum-format syntax too-long interrupted garbage */
};

struct frame_dec {
    uint8_t state;      /* outside a frame or in one */
    uint16_t len;       /* bytes of the frame so far, '$' included (< FRAME_MAX) */
    int16_t star;       /* index in line[] of the first '*', -1 if none */
    uint16_t gcount;    /* garbage bytes (not CR/LF) not yet reported */
    uint16_t glen;      /* bytes since the last end of line outside a frame */
    /* The line after '$' without its end of line: at most FRAME_MAX - 2 bytes, plus the
     * NUL the tokenizer writes after the last token. */
    char line[FRAME_MAX];
};

uint16_t crc16_ccitt(const uint8_t *data, uint16_t n); /* CRC-16/CCITT-FALSE */
uint16_t crc16_update(uint16_t crc, uint8_t byte);
void frame_init(struct frame_dec *d);
/* Feed one byte; at most one event per byte. FRAME_OK/FRAME_BAD fill *out; a FRAME_OK
 * frame's strings point into d->line and stay valid until the next call. */
enum frame_event frame_push(struct frame_dec *d, uint8_t byte, struct frame *out);

#endif
