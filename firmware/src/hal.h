/* hal.h: the hardware layer between tenslab's portable firmware core and one board.
 *
 * The core (the .c files of src/) is plain C99 with no heap, no OS and no floating point; it calls only
 * the functions declared below. A target (src/linux/, src/avr/, ...) implements them and
 * provides "board.h" (on the include path) for the few compile-time facts the core needs.
 *
 *   target main():  hal_init(); fw_init(); for (;;) { n = hal_uart_read(buf, sizeof buf);
 *                   fw_rx(buf, n); fw_tick(); }
 *
 * fw_tick() runs the closed loops, speed ramps, stall detection, watchdog and telemetry;
 * call it at least every 10 ms (every 1-2 ms is better: the control period is the call
 * period). fw_rx() may be given any number of bytes (0 included), as they arrive.
 *
 * Units everywhere are the wire's: um for linear actuators, encoder counts for spools, mA,
 * ms. The robot's channel table comes from the generated robot header (tenslab.firmware.config),
 * included by the core as ROBOT_HEADER (default "robot.h").
 */
#ifndef TENSLAB_HAL_H
#define TENSLAB_HAL_H

#include <stdint.h>

#include "board.h" /* target facts: see "board.h contract" below */

/* ---- board.h contract (each is optional; the defaults here suit a hosted build) ------------
 * HAL_PGM          attribute that puts a const table/string in program memory (AVR: PROGMEM)
 * HAL_PGM_BYTE(p)  read one byte of such data (AVR: pgm_read_byte(p))
 * HAL_PSTR(s)      a string literal kept in program memory (AVR: PSTR(s))
 * HAL_PGM_COPY(d, s, n)  optional: copy n bytes of such data to RAM (AVR: memcpy_P)
 * HAL_DEAD_BAND(c)  optional: the least dead band (units) of channel config *c the board's
 *                  position sensor allows (AVR: 0.7 of a 10-bit pot's step); default speed/400
 * HAL_BAD_BURST    optional: the BADFRAME reports' token bucket size (default 50, one second's
 *                  worth); a board that blocks on a small TX ring sends fewer at once (AVR: 4)
 * HAL_FW_NAME      the fw= field of HELLO, e.g. "tenslab-c/0.1.0+avr"
 */
#ifndef HAL_PGM
#define HAL_PGM
#endif
#ifndef HAL_PGM_BYTE
#define HAL_PGM_BYTE(p) (*(const uint8_t *)(p))
#endif
#ifndef HAL_PSTR
#define HAL_PSTR(s) (s)
#endif

#define HAL_NO_VALUE INT32_MIN /* a reading with no sensor behind it (LEN's "-") */

/* ---- time ------------------------------------------------------------------------------- */
void hal_init(void);
uint32_t hal_ms(void); /* milliseconds since power-on, monotonic (wraps after 49 days) */

/* ---- the host's byte stream (UART, USB CDC, a pty) --------------------------------------- */
/* Non-blocking: copies up to max received bytes into buf, returns how many (0: none). */
uint16_t hal_uart_read(uint8_t *buf, uint16_t max);
/* Sends n bytes (one whole frame at a time, n <= 512). May block until they are queued;
 * must never drop bytes silently (a board with a small TX ring waits for room). */
void hal_uart_write(const uint8_t *buf, uint16_t n);

/* ---- per channel actuator I/O (ch < FW_NCH, always checked by the core) -------------------- */
/* The channel's own position sensor: potentiometer (lin, um) or encoder (spool, counts). */
int32_t hal_position(uint8_t ch);
/* Drive the motor: pwm 1..255 (duty), dir 1 = towards larger positions, 0 = smaller. */
void hal_drive(uint8_t ch, uint8_t pwm, uint8_t dir);
/* Stop the motor: release 0 = brake/hold where it is; 1 = unpowered (a spool pays out). */
void hal_stop(uint8_t ch, uint8_t release);

/* ---- sensors ----------------------------------------------------------------------------- */
int32_t hal_edge_length(uint8_t ch); /* the edge-length sensor on channel ch's edge, um, or HAL_NO_VALUE */
int32_t hal_current(uint8_t ch);     /* the motor current, mA */
/* IMU: w x y z in millionths, ax ay az in mm/s^2 (the wire's integers). 1 = valid, 0 = no reading. */
uint8_t hal_imu(int32_t out[7]);

#define HAL_GNDH_MAX 8 /* stances in STAT's gndh (docs/protocol.md: at most 8) */
struct hal_ground {
    uint64_t gnd;                    /* nodes touching the floor (node i = bit i) */
    uint32_t count;                  /* stances counted since boot (gndh's n) */
    uint8_t n;                       /* how many entries of hist are valid, <= HAL_GNDH_MAX */
    uint64_t hist[HAL_GNDH_MAX];     /* the last stances, oldest first */
};
/* Ground contacts: 1 and *g filled if the board has ground sensors (STAT's gnd/gndh), else 0. */
uint8_t hal_ground(struct hal_ground *g);

/* ---- non-volatile state (EEPROM, a file) ------------------------------------------------- */
/* What survives a reset: the boot counter, the ESTOP latch and the estops count. The core
 * fills magic/check itself and refuses a record whose check does not match. */
struct fw_persist {
    uint32_t magic;  /* FW_PERSIST_MAGIC */
    uint32_t boot;   /* boots so far (HELLO/STAT boot=) */
    uint32_t estops; /* ESTOP requests accepted, ever */
    uint8_t estop;   /* 1 = ESTOP latched */
    uint8_t pad[1];
    uint16_t check;  /* CRC-16/CCITT-FALSE of the bytes before it */
};
#define FW_PERSIST_MAGIC 0x54534C31UL /* "TSL1" */
/* Copies the stored record into *p; 1 if there is one, 0 if nothing was ever saved. */
uint8_t hal_persist_load(struct fw_persist *p);
/* Stores *p (atomically where the medium allows: a crash leaves the old or the new record). */
void hal_persist_save(const struct fw_persist *p);

/* ---- what the core offers the target ------------------------------------------------------ */
void fw_init(void);                           /* after hal_init(): boot, RESET latch, EV BOOT */
void fw_rx(const uint8_t *buf, uint16_t n);   /* bytes from the host, as they arrive */
void fw_tick(void);                           /* control loop and timed behaviour */
uint64_t fw_driven_mask(void);                /* channels being driven now (the plant link's mv) */

#endif
