/* The ATmega2560 board (Arduino Mega 2560 + a carrier for 24 actuators): pin map and the
 * constants the firmware and the simavr harness (firmware/simavr/harness.c) share.
 *
 * 24 channels exceed the Mega's 16 ADC inputs and 15 PWM pins, so the carrier uses parts a
 * lab solders from stock (docs/firmware.md, "The ATmega2560 build"):
 *
 *   motor drivers   24 H-bridge channels (e.g. 12 x DRV8833 or 3 x 8-channel boards), each with an
 *                   EN (drive on/off, PWM-able) and a DIR input.
 *   EN, ch 0-7      PORTA PA0..PA7  = Mega D22..D29
 *   EN, ch 8-15     PORTC PC0..PC7  = Mega D37..D30 (PC0 is D37)
 *   EN, ch 16-23    PORTL PL0..PL7  = Mega D49..D42 (PL0 is D49)
 *   DIR, COAST      six 74HC595 shift registers in a chain on the SPI port (MOSI D51 = PB2,
 *                   SCK D52 = PB1, latch RCLK on D53 = PB0/SS): 48 bits, DIR and COAST of each
 *                   channel. Sent COAST 23..16, 15..8, 7..0, DIR 23..16, 15..8, 7..0 (each byte
 *                   MSB first); the latch's rising edge applies them. DIR 1 = towards larger
 *                   positions; COAST 1 = the bridge unpowered (a released spool pays out),
 *                   COAST 0 with EN low = brake.
 *   potentiometers  24, through three 74HC4051 8:1 analog multiplexers: mux k (channels 8k..8k+7)
 *                   into ADC k (A0, A1, A2); the three share the select lines S0..S2 on
 *                   PK0..PK2 = Mega A8..A10 (used as digital outputs). AVcc (5 V) reference.
 *                   A pot reads POT_LO_UM.. at 0 V to the channel's POT_HI_UM at 5 V.
 *   sensor board    UART1 (RX1 = D19, TX1 = D18) at 1 Mbaud (U2X, UBRR1 = 1): a small board that
 *                   carries the edge-length sensors, current sense, IMU, ground contacts and (for
 *                   spool robots) the quadrature encoder counters, and sends their values in
 *                   binary frames (below). The AVR only listens.
 *   host            UART0 (USB, D0/D1) at 115200 baud, U2X.
 *   status LED      D13 = PB7: on while ESTOP is latched.
 */
#ifndef TENSLAB_BOARD_H
#define TENSLAB_BOARD_H

/* hal.h's board contract: strings and tables in flash (the harness includes this file too) */
#ifdef __AVR__
#include <avr/pgmspace.h>
#define HAL_PGM PROGMEM
#define HAL_PGM_BYTE(p) pgm_read_byte(p)
#define HAL_PSTR(s) PSTR(s)
#define HAL_PGM_COPY(d, s, n) memcpy_P((d), (s), (n))
#endif
#define HAL_FW_NAME "tenslab-c/0.1.0+avr"
/* BADFRAME reports come at 50 a second (the rate) but at most 4 at once: a burst of 50
 * (~1.5 kB) takes 130 ms to leave at 115200 baud, the main loop waiting on the 256-byte TX
 * ring while a flood overran the 64-byte RX ring. 4 x ~35 bytes fit the TX ring. */
#define HAL_BAD_BURST 4
/* A 10-bit pot over a ~110 mm stroke reads in steps of ~107 um: the core's dead band (speed/400,
 * 50 um at 20 mm/s) would hunt between two steps; 0.7 steps always holds one reading. */
#define HAL_DEAD_BAND(c) ((c)->kind == FW_LIN ? ((c)->max - (c)->min + 2 * POT_MARGIN_UM) / 1460 + 1 : 0)

#define BOARD_F_CPU 16000000UL
#define BOARD_HOST_BAUD 115200UL
#define BOARD_SENSOR_BAUD 1000000UL

/* Sensor-board frame (UART1, the board's TX to the AVR's RX1), little-endian:
 *   0xA5 0x5A type len payload[len] crc_lo crc_hi
 * crc: CRC-16/CCITT-FALSE over type, len and the payload.
 *   type 1, SENSE:  flags u8 (bit0 imu fitted, bit1 ground contacts fitted), n u8,
 *                   len[n] u32 (um, 0xFFFFFFFF = no sensor), cur[n] u16 (mA),
 *                   imu 7 x i32 (if bit0), gnd u32, gndn u16, gndk u8, gndh[gndk] u32 (if bit1)
 *   type 2, ENC:    n u8, cnt[n] i32: the encoder counters (spool channels; lin channels send 0)
 */
#define SB_SYNC0 0xA5
#define SB_SYNC1 0x5A
#define SB_SENSE 1
#define SB_ENC 2
#define SB_MAX_PAYLOAD 240
#define SB_FLAG_IMU 1
#define SB_FLAG_GND 2

/* Potentiometer span: the stroke's sensor range beyond the enforced min/max (um). */
#define POT_MARGIN_UM 5000L

/* The harness's view of the pins (simavr port letters and bits). */
#define PIN_EN_PORTS "ACL"   /* channel 8k+b: port PIN_EN_PORTS[k], bit b */
#define PIN_LATCH_PORT 'B'
#define PIN_LATCH_BIT 0
#define PIN_MUX_PORT 'K'     /* select S0..S2 = bits 0..2 */
#define PIN_LED_PORT 'B'
#define PIN_LED_BIT 7

#endif
