/* hal_test.c: the unit tests' hardware layer (see hal_test.h). Every frame the firmware
 * writes is checked here: '$' ... '*XXXX\n', at most 512 bytes, printable, correct CRC. */
#include "hal_test.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "frame.h"

char test_out[OUT_MAX + 1];
uint32_t test_out_n, test_frames_out;
uint64_t test_jam;
static uint32_t clock_ms;
static int64_t pos_mu[FW_NCH];
static uint8_t pwm[FW_NCH], dir[FW_NCH], rel[FW_NCH];
static struct fw_persist stored;
static uint8_t have_stored;

void test_out_clear(void) { test_out_n = 0; test_out[0] = '\0'; }

void test_hal_reset(void)
{
    uint8_t i;
    struct fw_chan_cfg c;
    clock_ms = 0;
    for (i = 0; i < FW_NCH; i++) {
        fw_channel(i, &c);
        pos_mu[i] = (int64_t)c.start * 1000;
        pwm[i] = 0;
        rel[i] = 0;
    }
    test_jam = 0;
    test_out_clear();
}

void test_wipe_persist(void) { have_stored = 0; }
void test_corrupt_persist(void) { stored.estops ^= 4; }
uint32_t test_persist_saves;

void hal_init(void) {}
uint32_t hal_ms(void) { return clock_ms; }
void test_set_ms(uint32_t ms) { clock_ms = ms; }
uint16_t hal_uart_read(uint8_t *buf, uint16_t max) { (void)buf; (void)max; return 0; }

static void fail(const char *why, const uint8_t *buf, uint16_t n)
{
    fprintf(stderr, "hal_test: bad frame out (%s): %.*s\n", why, (int)n, (const char *)buf);
    abort();
}

void hal_uart_write(const uint8_t *buf, uint16_t n)
{
    uint16_t i, crc;
    char hex[5];
    if (n < 8 || n > 512) fail("length", buf, n);
    if (buf[0] != '$' || buf[n - 1] != '\n' || buf[n - 6] != '*') fail("shape", buf, n);
    for (i = 1; i < n - 6; i++)
        if (buf[i] < 0x20 || buf[i] > 0x7E || buf[i] == '$' || buf[i] == '*') fail("charset", buf, n);
    crc = crc16_ccitt(buf + 1, (uint16_t)(n - 7));
    snprintf(hex, sizeof hex, "%04X", crc);
    if (memcmp(hex, buf + n - 5, 4)) fail("crc", buf, n);
    test_frames_out++;
    if (test_out_n + n > OUT_MAX) test_out_n = 0; /* a soak: keep the newest */
    memcpy(test_out + test_out_n, buf, n);
    test_out_n += n;
    test_out[test_out_n] = '\0';
}

int32_t hal_position(uint8_t ch)
{
    if (ch >= FW_NCH) abort(); /* the core never asks for a channel that does not exist */
    return (int32_t)((pos_mu[ch] + (pos_mu[ch] >= 0 ? 500 : -500)) / 1000);
}
int32_t test_motor(uint8_t ch) { return hal_position(ch); }

void hal_drive(uint8_t ch, uint8_t p, uint8_t d)
{
    if (ch >= FW_NCH || p == 0) abort();
    pwm[ch] = p;
    dir[ch] = d;
    rel[ch] = 0;
}

void hal_stop(uint8_t ch, uint8_t release)
{
    if (ch >= FW_NCH) abort();
    pwm[ch] = 0;
    rel[ch] = release;
}

int32_t hal_edge_length(uint8_t ch)
{
    if (ch >= FW_NCH) abort();
    return 100000 + hal_position(ch) / 2;
}
int32_t hal_current(uint8_t ch)
{
    if (ch >= FW_NCH) abort();
    return pwm[ch] ? 220 : 20;
}
uint8_t hal_imu(int32_t out[7])
{
    static const int32_t v[7] = {-362214, 881143, -117673, -280250, -5681, -5615, -5695};
    memcpy(out, v, sizeof v);
    return 1;
}
uint8_t hal_ground(struct hal_ground *g)
{
    g->gnd = 0x482;
    g->count = 3;
    g->n = 3;
    g->hist[0] = 0x142;
    g->hist[1] = 0x502;
    g->hist[2] = 0x482;
    return 1;
}
uint8_t hal_persist_load(struct fw_persist *p)
{
    if (have_stored) *p = stored;
    return have_stored;
}
void hal_persist_save(const struct fw_persist *p)
{
    stored = *p;
    have_stored = 1;
    test_persist_saves++;
}

void test_step(uint32_t ms)
{
    uint32_t k;
    uint8_t i;
    struct fw_chan_cfg c;
    for (k = 0; k < ms; k++) {
        clock_ms++;
        for (i = 0; i < FW_NCH; i++) {
            fw_channel(i, &c);
            if (test_jam >> i & 1) continue;
            if (rel[i] && c.kind == FW_SPOOL) pos_mu[i] += c.speed;
            else if (pwm[i]) pos_mu[i] += (dir[i] ? 1 : -1) * (int64_t)c.speed * pwm[i] / 255;
            if (pos_mu[i] < (int64_t)c.min * 1000) pos_mu[i] = (int64_t)c.min * 1000;
            if (pos_mu[i] > (int64_t)c.max * 1000) pos_mu[i] = (int64_t)c.max * 1000;
        }
        fw_tick();
    }
}
