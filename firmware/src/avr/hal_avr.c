/* hal_avr.c: the hardware layer of hal.h on an ATmega2560 (Arduino Mega 2560) with the
 * carrier of board.h. Interrupt-driven throughout; the main loop never waits for hardware
 * except for room in the TX ring.
 *
 *   UART0 (host)      115200 8N1, U2X set before UBRR0L (UBRR 16: 117647 baud, +2.1 %).
 *                     RX: a 64-byte ring filled by USART0_RX_vect. 64 bytes are 5.6 ms of
 *                     wire at 115200: the main loop drains it every pass (a pass is well under
 *                     1 ms except while a reply is queued, and queueing never waits longer than
 *                     the TX ring takes to drain its last 64 bytes); a longer stall loses bytes,
 *                     which the frame CRC turns into a rejected frame, never a wrong command.
 *                     TX: a 256-byte ring drained by USART0_UDRE_vect (a 24-value POS reply,
 *                     ~190 bytes, is queued at once).
 *   ms clock          Timer0 CTC, 16 MHz / 64 / 250 = 1 kHz; its ISR also runs the EN PWM
 *                     (8 slots: 125 Hz, duty in eighths) and starts shift-register refreshes.
 *   potentiometers    ADC free-running in its ISR over mux select 0..7 x ADC0..2 (125 kHz ADC
 *                     clock, 104 us a conversion: all 24 every 2.5 ms).
 *   DIR/COAST         6 bytes to the 74HC595 chain by SPI (fosc/4) from SPI_STC_vect, then
 *                     a latch pulse on PB0; sent only when a bit changed.
 *   sensor board      UART1 at 1 Mbaud (U2X, UBRR 1): its ISR collects one frame at a time;
 *                     the main loop checks the CRC and takes the values (hal_uart_read).
 *   EEPROM            two slots for struct fw_persist, written alternately with a sequence
 *                     byte: a reset during a write leaves the other slot valid.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <string.h>
#include <util/atomic.h>

#include "frame.h"
#include "hal.h"
#include "board.h"
#include "fw.h"

#define AVR_NCH FW_NCH
#if FW_NCH > 24
#error "the ATmega2560 carrier (board.h) drives at most 24 channels: 24 EN pins, 24 pots on 3 x 8 mux inputs"
#endif

/* ---- UART0: the host ------------------------------------------------------------------ */
#define RX_RING 64  /* power of two */
#define TX_RING 256 /* power of two */
static volatile uint8_t rx_buf[RX_RING];
static volatile uint8_t rx_head, rx_tail; /* head written by the ISR */
static volatile uint16_t rx_lost;
static volatile uint8_t tx_buf[TX_RING];
static volatile uint8_t tx_head, tx_tail; /* tail advanced by the ISR (8-bit indices wrap at 256) */

ISR(USART0_RX_vect)
{
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & (RX_RING - 1));
    if (next == rx_tail) {
        rx_lost++;
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

ISR(USART0_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)(tx_tail + 1);
}

/* ---- UART1: the sensor board ------------------------------------------------------------ */
static volatile uint8_t sb_buf[SB_MAX_PAYLOAD + 4]; /* type len payload crc */
static volatile uint8_t sb_state, sb_pos, sb_need, sb_ready;

ISR(USART1_RX_vect)
{
    uint8_t b = UDR1;
    if (sb_ready)
        return; /* the main loop has not taken the last frame: skip this one */
    switch (sb_state) {
    case 0: sb_state = b == SB_SYNC0 ? 1 : 0; break;
    case 1: sb_state = b == SB_SYNC1 ? 2 : (b == SB_SYNC0 ? 1 : 0); break;
    case 2: sb_buf[0] = b; sb_state = 3; break;
    case 3:
        if (b > SB_MAX_PAYLOAD) { sb_state = 0; break; }
        sb_buf[1] = b; sb_pos = 2; sb_need = (uint8_t)(b + 4); sb_state = 4;
        break;
    default:
        sb_buf[sb_pos++] = b;
        if (sb_pos == sb_need) { sb_ready = 1; sb_state = 0; }
    }
}

/* the values the sensor board last sent */
static int32_t s_len[AVR_NCH];
static uint16_t s_cur[AVR_NCH];
static int32_t s_enc[AVR_NCH];
static int32_t s_imu[7];
static uint8_t s_have_imu, s_have_gnd;
static struct hal_ground s_gnd;
static uint16_t sb_bad;

/* the core's CRC-16/CCITT-FALSE (four bits at a time): a bit-at-a-time one over each 180-byte
 * sensor frame (100 a second) was a fifth of the AVR's idle cycles */
static uint16_t crc16(const volatile uint8_t *p, uint8_t n)
{
    return crc16_ccitt((const uint8_t *)p, n); /* (the ISR leaves sb_buf alone while sb_ready) */
}

static uint32_t get32(const volatile uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void sb_take(void)
{
    if (!sb_ready)
        return;
    uint8_t len = sb_buf[1];
    const volatile uint8_t *p = sb_buf + 2;
    uint16_t crc = crc16(sb_buf, (uint8_t)(len + 2));
    if (crc != (uint16_t)(p[len] | (p[len + 1] << 8))) {
        sb_bad++;
    } else if (sb_buf[0] == SB_ENC && len == 1 + 4 * AVR_NCH && p[0] == AVR_NCH) {
        for (uint8_t i = 0; i < AVR_NCH; i++)
            s_enc[i] = (int32_t)get32(p + 1 + 4 * i);
    } else if (sb_buf[0] == SB_SENSE && len >= 2 + 6 * AVR_NCH && p[1] == AVR_NCH) {
        uint8_t flags = p[0];
        const volatile uint8_t *q = p + 2, *end = p + len;
        for (uint8_t i = 0; i < AVR_NCH; i++, q += 4)
            s_len[i] = (int32_t)get32(q);
        for (uint8_t i = 0; i < AVR_NCH; i++, q += 2)
            s_cur[i] = (uint16_t)(q[0] | (q[1] << 8));
        s_have_imu = 0;
        if ((flags & SB_FLAG_IMU) && q + 28 <= end) {
            for (uint8_t i = 0; i < 7; i++, q += 4)
                s_imu[i] = (int32_t)get32(q);
            s_have_imu = 1;
        }
        s_have_gnd = 0;
        if ((flags & SB_FLAG_GND) && q + 7 <= end) {
            s_gnd.gnd = get32(q);
            s_gnd.count = (uint32_t)(q[4] | (q[5] << 8));
            uint8_t k = q[6];
            q += 7;
            if (k > HAL_GNDH_MAX)
                k = HAL_GNDH_MAX;
            if (q + 4 * k <= end) {
                for (uint8_t i = 0; i < k; i++, q += 4)
                    s_gnd.hist[i] = get32(q);
                s_gnd.n = k;
                s_have_gnd = 1;
            }
        }
    } else {
        sb_bad++;
    }
    sb_ready = 0;
}

/* ---- motors: EN (PWM in eighths) and the DIR/COAST shift registers ----------------------- */
static volatile uint8_t duty[AVR_NCH]; /* 0..8 slots of 8 */
static uint8_t sr[6];                  /* DIR 0-7, 8-15, 16-23, COAST 0-7, 8-15, 16-23 */
static volatile uint8_t sr_dirty, sr_busy, sr_idx;
static uint8_t sr_out[6];

static void sr_start(void) /* ISR context or interrupts off */
{
    /* sent farthest first: DIR 23..16 ... COAST 7..0 */
    for (uint8_t i = 0; i < 6; i++)
        sr_out[i] = sr[5 - i];
    sr_dirty = 0;
    sr_busy = 1;
    sr_idx = 1;
    PORTB &= (uint8_t)~_BV(PB0);
    SPDR = sr_out[0];
}

ISR(SPI_STC_vect)
{
    if (sr_idx < 6) {
        SPDR = sr_out[sr_idx++];
        return;
    }
    PORTB |= _BV(PB0); /* RCLK rising edge: outputs take the new bits */
    sr_busy = 0;
}

static volatile uint32_t ms_now;
static uint8_t pwm_slot;

ISR(TIMER0_COMPA_vect)
{
    ms_now++;
    pwm_slot = (uint8_t)((pwm_slot + 1) & 7);
    uint8_t a = 0, c = 0, l = 0, m = 1;
    for (uint8_t b = 0; b < 8; b++, m = (uint8_t)(m << 1)) {
        if (b < AVR_NCH && duty[b] > pwm_slot) a |= m;
        if (b + 8 < AVR_NCH && duty[b + 8] > pwm_slot) c |= m;
        if (b + 16 < AVR_NCH && duty[b + 16] > pwm_slot) l |= m;
    }
    PORTA = a;
    PORTC = c;
    PORTL = l;
    if (sr_dirty && !sr_busy)
        sr_start();
}

/* ---- potentiometers: ADC over the multiplexers ------------------------------------------- */
static volatile uint16_t adc_val[24];
static uint8_t adc_sel, adc_k;

ISR(ADC_vect)
{
    uint16_t v = ADC;
    adc_val[8 * adc_k + adc_sel] = v;
    if (++adc_k == 3) {
        adc_k = 0;
        adc_sel = (uint8_t)((adc_sel + 1) & 7);
        PORTK = (uint8_t)((PORTK & ~7) | adc_sel); /* 74HC4051 S0..S2 */
    }
    ADMUX = (uint8_t)(_BV(REFS0) | adc_k);
    ADCSRA |= _BV(ADSC);
}

/* each lin channel's potentiometer: position at 0 V and the span to 5 V (um) */
static int32_t pot_lo[AVR_NCH];
static uint32_t pot_k[AVR_NCH]; /* span * 1024 / 1023; span < 2^22 um keeps a * k in 32 bits */
static uint8_t is_spool[AVR_NCH]; /* a byte each: `mask & (1UL << ch)` is a shift loop on an AVR */

/* ---- hal.h ----------------------------------------------------------------------------- */
void hal_init(void)
{
    cli();
    /* host UART: U2X first, then the baud (simavr computes the baud on the UBRR0L write) */
    UCSR0A = _BV(U2X0);
    UBRR0H = 0;
    UBRR0L = (uint8_t)(BOARD_F_CPU / 8 / BOARD_HOST_BAUD - 1); /* 16 */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    /* sensor board: receive only */
    UCSR1A = _BV(U2X1);
    UBRR1H = 0;
    UBRR1L = (uint8_t)(BOARD_F_CPU / 8 / BOARD_SENSOR_BAUD - 1); /* 1 */
    UCSR1C = _BV(UCSZ11) | _BV(UCSZ10);
    UCSR1B = _BV(RXEN1) | _BV(RXCIE1);
    /* EN outputs low (brake), mux select, latch, SPI, LED */
    PORTA = 0; DDRA = 0xFF;
    PORTC = 0; DDRC = 0xFF;
    PORTL = 0; DDRL = 0xFF;
    PORTK &= (uint8_t)~7; DDRK |= 7;
    PORTB |= _BV(PB0);
    DDRB |= _BV(PB0) | _BV(PB1) | _BV(PB2) | _BV(PB7);
    SPCR = _BV(SPE) | _BV(MSTR) | _BV(SPIE);
    /* ms clock */
    TCCR0A = _BV(WGM01);
    OCR0A = 249;
    TCCR0B = _BV(CS01) | _BV(CS00);
    TIMSK0 = _BV(OCIE0A);
    /* ADC: AVcc reference, /128, interrupt; the first conversion starts the scan */
    ADMUX = _BV(REFS0);
    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);
    sei();
    ADCSRA |= _BV(ADSC);
    for (uint8_t i = 0; i < AVR_NCH; i++) {
        struct fw_chan_cfg c;
        fw_channel(i, &c);
        s_len[i] = HAL_NO_VALUE;
        pot_lo[i] = c.min - POT_MARGIN_UM;
        pot_k[i] = (uint32_t)(((uint64_t)(c.max - c.min + 2 * POT_MARGIN_UM) * 1024u + 511u) / 1023u);
        is_spool[i] = c.kind == FW_SPOOL;
    }
    sr_dirty = 1;
}

uint32_t hal_ms(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = ms_now; }
    return t;
}

uint16_t hal_uart_read(uint8_t *buf, uint16_t max)
{
    sb_take();
    uint16_t n = 0;
    while (n < max && rx_tail != rx_head) {
        buf[n++] = rx_buf[rx_tail];
        rx_tail = (uint8_t)((rx_tail + 1) & (RX_RING - 1));
    }
    return n;
}

void hal_uart_write(const uint8_t *buf, uint16_t n)
{
    while (n--) {
        uint8_t next = (uint8_t)(tx_head + 1);
        while (next == tx_tail)
            ; /* the ring is full: UDRE drains it (interrupts stay on) */
        tx_buf[tx_head] = *buf++;
        tx_head = next;
        UCSR0B |= _BV(UDRIE0);
    }
}

int32_t hal_position(uint8_t ch)
{
    if (is_spool[ch]) {
        int32_t v;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { v = s_enc[ch]; }
        return v;
    }
    uint16_t a;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { a = adc_val[ch]; }
    /* lo + a/1023 of the span, as (a * span*1024/1023) >> 10: a 32-bit multiply and a shift
     * (a 64-bit division here cost ~5000 cycles a call, 24 channels twice a tick) */
    return pot_lo[ch] + (int32_t)(((uint32_t)a * pot_k[ch] + 512u) >> 10);
}

static const uint8_t bit_mask[8] = {1, 2, 4, 8, 16, 32, 64, 128};

static void set_bit(uint8_t *bytes, uint8_t i, uint8_t v)
{
    uint8_t m = bit_mask[i & 7];
    uint8_t old = bytes[i >> 3];
    uint8_t now = v ? (uint8_t)(old | m) : (uint8_t)(old & ~m);
    if (now != old) {
        bytes[i >> 3] = now;
        sr_dirty = 1;
    }
}

void hal_drive(uint8_t ch, uint8_t pwm, uint8_t dir)
{
    uint8_t d = (uint8_t)((pwm + 16) >> 5);
    if (pwm && !d)
        d = 1;
    if (d > 8)
        d = 8;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        set_bit(sr, ch, dir);
        set_bit(sr + 3, ch, 0);
        duty[ch] = d;
    }
}

void hal_stop(uint8_t ch, uint8_t release)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        duty[ch] = 0;
        set_bit(sr + 3, ch, release);
    }
}

int32_t hal_edge_length(uint8_t ch)
{
    int32_t v = s_len[ch];
    return v == (int32_t)0xFFFFFFFFL ? HAL_NO_VALUE : v;
}

int32_t hal_current(uint8_t ch) { return s_cur[ch]; }

uint8_t hal_imu(int32_t out[7])
{
    if (!s_have_imu)
        return 0;
    memcpy(out, s_imu, sizeof s_imu);
    return 1;
}

uint8_t hal_ground(struct hal_ground *g)
{
    if (!s_have_gnd)
        return 0;
    *g = s_gnd;
    return 1;
}

/* ---- EEPROM ------------------------------------------------------------------------------ */
#define EE_SLOT(i) ((uint8_t *)(16 + (i) * 32))
static uint8_t ee_seq, ee_slot;

static uint8_t slot_ok(uint8_t i, struct fw_persist *p, uint8_t *seq)
{
    eeprom_read_block(p, EE_SLOT(i), sizeof *p);
    *seq = eeprom_read_byte(EE_SLOT(i) + sizeof *p);
    return p->magic == FW_PERSIST_MAGIC &&
           crc16((const volatile uint8_t *)p, (uint8_t)offsetof(struct fw_persist, check)) == p->check;
}

uint8_t hal_persist_load(struct fw_persist *p)
{
    struct fw_persist a, b;
    uint8_t sa, sb;
    uint8_t oa = slot_ok(0, &a, &sa), ob = slot_ok(1, &b, &sb);
    if (oa && ob) /* both valid: the newer by sequence (mod 256) */
        ob = (uint8_t)(sb - sa) < 128 && sb != sa;
    if (ob) {
        *p = b; ee_seq = sb; ee_slot = 1;
        return 1;
    }
    if (oa) {
        *p = a; ee_seq = sa; ee_slot = 0;
        return 1;
    }
    ee_slot = 1; /* the first save goes to slot 0 */
    return 0;
}

void hal_persist_save(const struct fw_persist *p)
{
    ee_slot ^= 1;
    ee_seq++;
    eeprom_update_block(p, EE_SLOT(ee_slot), sizeof *p);
    eeprom_update_byte(EE_SLOT(ee_slot) + sizeof *p, ee_seq);
    if (p->estop)
        PORTB |= _BV(PB7);
    else
        PORTB &= (uint8_t)~_BV(PB7);
}

#define TICK_MS 2
#define TICK_MAX_MS 8
#define TICK_QUEUE 16

/* ---- the target's main ---------------------------------------------------------------------- */
int main(void)
{
    static uint8_t buf[RX_RING];
    hal_init();
    fw_init();
    set_sleep_mode(SLEEP_MODE_IDLE);
#ifdef HAL_LOOP_PROBE /* toggles D12 (PB6) every pass: the harness's --probe reports the longest */
    DDRB |= _BV(PB6);
#endif
    uint32_t ticked = hal_ms();
    for (;;) {
        uint16_t n = hal_uart_read(buf, sizeof buf);
        fw_rx(buf, n);
        /* The control period: 2 ms, stretched to at most 8 ms while input waits. Measured in
         * simavr (24 channels): fw_tick 1.1 ms idle, up to 3.1 ms with every channel driven
         * (~33 bytes of wire at 115200); a byte of input costs up to 40 us (a flood of '$')
         * and the wire brings one every 87 us. A tick starts only with fewer than
         * TICK_QUEUE bytes waiting, so the ring (64) holds what comes during it (16 + 33). */
        uint32_t now = hal_ms(), since = now - ticked;
        uint8_t queued = (uint8_t)((rx_head - rx_tail) & (RX_RING - 1));
        if (since >= TICK_MS && (queued < TICK_QUEUE || since >= TICK_MAX_MS)) {
            ticked = now;
            fw_tick();
        }
#ifdef HAL_LOOP_PROBE
        PINB = _BV(PB6);
#endif
        /* Nothing to do until an interrupt: sleep (IDLE keeps the UARTs, Timer0 and the ADC
         * running), and straight back to sleep after an interrupt that left nothing to do (the
         * ADC's, every 104 us). Checked with interrupts off, then sei + sleep: the instruction
         * after sei runs before any interrupt, so a byte that comes after the check still ends
         * the sleep. On the board it saves power; in simavr a sleeping AVR costs no simulation,
         * so the harness keeps real time on a busy machine. */
        cli();
        while (rx_head == rx_tail && !sb_ready && (uint16_t)((uint16_t)ms_now - (uint16_t)ticked) < TICK_MS) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
            cli();
        }
        sei();
    }
}
