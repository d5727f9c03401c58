/* fw.c: the portable firmware core of wire protocol v1, revision 2 (docs/protocol.md).
 *
 * Verbs, replies and the reply cache; latches (ESTOP kept through hal_persist_*), the
 * watchdog, the closed loop of each channel with its speed limit and stall detection,
 * telemetry and events. It mirrors tenslab/sim/firmware.py (the Python reference firmware)
 * on a serial line: one host, so no observers. Integer arithmetic only; no heap.
 *
 * RAM (static, sized on purpose):
 *   tx[512]           one reply frame: the protocol's maxlen
 *   dec.line[512]     the decoder's line buffer: maxlen
 *   cache 4 x 100     the replies of the last 4 checked state-changing frames (revision 2
 *                     asks for >= 4); every such reply is <= 96 bytes (the longest, an
 *                     ER 4 RANGE with four 10-digit numbers, is ~80), a longer one is not kept
 *   chan[FW_NCH]      20 bytes a channel (48 x 20 = 960 at most)
 */
#include <stddef.h>
#include <string.h>

#include "fw.h"
#include "frame.h"

#define CACHE_N 4
#define CACHE_REPLY 96
#define BAD_RATE 50            /* BADFRAME reports a second (token bucket, docs/protocol.md) */
#ifdef HAL_BAD_BURST           /* the bucket's size: a board whose TX ring is small sends fewer at once */
#define BAD_BURST HAL_BAD_BURST
#else
#define BAD_BURST BAD_RATE
#endif
#define BAD_TOKEN 1000u        /* one report in the bucket's milli-units */
#define TEL_MIN 20u
#define TEL_MAX 60000u
#define PWM_MIN 48             /* a driven motor always gets enough duty to move (stall detection) */
#define P_BAND_MS 50           /* full duty at an error of 50 ms of travel at the channel's speed */
#define MAX_DT_MS 1000u        /* a late tick never ramps more than 1 s of travel */

enum { L_ESTOP = 1, L_WDOG = 2, L_FAULT = 4, L_RESET = 8 };

static const struct fw_chan_cfg chan_cfg[FW_NCH] HAL_PGM = { FW_CHANNELS };

struct chan_state {
    int32_t target;   /* where the host wants it, always within [min, max] */
    int32_t setpoint; /* the speed-limited ramp towards target */
    int32_t ref_pos;  /* stall detection: position at the last progress ... */
    uint32_t ref_ms;  /* ... and when */
    uint16_t rem;     /* ramp remainder, units/1000 */
    uint16_t db;      /* dead band, band of full duty and least progress (units): computed once */
    uint16_t band;    /* at boot, a 32-bit division costs ~650 cycles on an AVR and fw_tick */
    uint16_t least;   /* would do three a channel every ms */
    uint16_t spd_q, spd_r; /* speed = 1000 spd_q + spd_r (the ramp's units per ms and remainder) */
    uint32_t duty_k;  /* 255 * 65536 / band: duty = a * 255 / band as a multiply and a shift */
    int32_t lag_max;  /* set_target: a setpoint this far from the actuator restarts from it */
    uint8_t driving;  /* the motor is powered towards the setpoint */
    uint8_t released; /* watchdog release: unpowered (spools pay out) */
};

struct cache_entry {
    uint16_t id, crc;
    uint8_t used, len;
    char reply[CACHE_REPLY];
};

static struct frame_dec dec;
static struct frame fr;
static char tx[FRAME_MAX];
static uint16_t txn, tx_id;
static uint8_t txover;
static struct chan_state chan[FW_NCH];
static struct cache_entry cache[CACHE_N];
static uint8_t cache_next;
static uint8_t latches;
static uint64_t flt;
static uint32_t boot, estops, bad;
static uint32_t boot_ms, now_ms, last_tick;
static uint8_t wd_armed;
static uint32_t last_rx;
static uint32_t tel_period, tel_next;
static uint32_t tokens, tok_ms, suppressed;

/* ---- helpers ---------------------------------------------------------------------------- */
void fw_channel(uint8_t ch, struct fw_chan_cfg *out)
{
    const uint8_t *p = (const uint8_t *)&chan_cfg[ch < FW_NCH ? ch : 0];
    uint8_t *q = (uint8_t *)out;
#ifdef HAL_PGM_COPY
    HAL_PGM_COPY(q, p, sizeof *out); /* AVR: memcpy_P, ~4x faster than a byte loop (fw_tick copies 24 a pass) */
#else
    uint16_t i;
    for (i = 0; i < sizeof *out; i++)
        q[i] = HAL_PGM_BYTE(p + i);
#endif
}

int32_t fw_target(uint8_t ch) { return ch < FW_NCH ? chan[ch].target : 0; }
uint8_t fw_latches(void) { return latches; }
uint32_t fw_estops(void) { return estops; }

static uint8_t due(uint32_t now, uint32_t at) { return (int32_t)(now - at) >= 0; }

static int32_t clamp(int32_t v, int32_t lo, int32_t hi) { return v < lo ? lo : v > hi ? hi : v; }

static uint8_t eq_P(const char *ram, const char *pgm) /* RAM string == program-memory string */
{
    uint8_t c;
    for (;; ram++, pgm++) {
        c = HAL_PGM_BYTE(pgm);
        if ((uint8_t)*ram != c) return 0;
        if (!c) return 1;
    }
}

/* -?[0-9]{1,9} (codec/firmware.py's _INTEGER): |v| < 10^9 fits int32 */
static uint8_t parse_int(const char *s, int32_t *v)
{
    int32_t x = 0;
    uint8_t neg = 0, n = 0;
    if (*s == '-') { neg = 1; s++; }
    for (; *s; s++) {
        if (*s < '0' || *s > '9' || ++n > 9) return 0;
        x = x * 10 + (*s - '0');
    }
    if (!n) return 0;
    *v = neg ? -x : x;
    return 1;
}

/* [0-9]{1,10} within 0..4294967295 (the conditional CLEAR's count) */
static uint8_t parse_count(const char *s, uint32_t *v)
{
    uint32_t x = 0;
    uint8_t n = 0;
    for (; *s; s++) {
        uint32_t d;
        if (*s < '0' || *s > '9' || ++n > 10) return 0;
        d = (uint32_t)(*s - '0');
        if (x > (0xFFFFFFFFu - d) / 10u) return 0;
        x = x * 10u + d;
    }
    if (!n) return 0;
    *v = x;
    return 1;
}

/* ---- the reply being built ------------------------------------------------------------------- */
static void tx_c(char c)
{
    if (txn < FRAME_MAX - 6) tx[txn++] = c; /* room for "*XXXX\n" */
    else txover = 1;
}
static void tx_s(const char *s) { while (*s) tx_c(*s++); }
static void tx_P(const char *p)
{
    uint8_t c;
    while ((c = HAL_PGM_BYTE(p++)) != 0) tx_c((char)c);
}
/* Decimal by subtracting powers of ten: on an AVR a 32-bit division is ~650 cycles, and a
 * 24-value POS or LEN reply took ~140 of them (~6 ms at 16 MHz). */
static const uint32_t pow10_u32[9] = {1000000000u, 100000000u, 10000000u, 1000000u, 100000u,
                                      10000u, 1000u, 100u, 10u};
static void tx_u32(uint32_t v)
{
    uint8_t i, started = 0;
    for (i = 0; i < 9; i++) {
        char c = '0';
        while (v >= pow10_u32[i]) { v -= pow10_u32[i]; c++; }
        if (c != '0' || started) { tx_c(c); started = 1; }
    }
    tx_c((char)('0' + v));
}
static void tx_i32(int32_t v)
{
    if (v < 0) { tx_c('-'); tx_u32((uint32_t)(-(v + 1)) + 1u); }
    else tx_u32((uint32_t)v);
}
static void tx_hex(uint64_t v)
{
    char d[16];
    uint8_t n = 0;
    do { d[n++] = "0123456789abcdef"[v & 15u]; v >>= 4; } while (v);
    while (n) tx_c(d[--n]);
}
static void tx_begin(uint16_t id)
{
    txn = 0;
    txover = 0;
    tx_id = id;
    tx_c('$');
    tx_u32(id);
}
static void tx_end(void)
{
    uint16_t crc;
    uint8_t i;
    if (txover) { /* never happens with 48 channels of 10 digits; never send a cut frame */
        tx_begin(tx_id);
        tx_P(HAL_PSTR(" ER 10 INTERNAL reply-too-long"));
    }
    crc = crc16_ccitt((const uint8_t *)tx + 1, (uint16_t)(txn - 1));
    tx[txn++] = '*';
    for (i = 0; i < 4; i++)
        tx[txn++] = "0123456789ABCDEF"[(crc >> (12 - 4 * i)) & 15u];
    tx[txn++] = '\n';
    hal_uart_write((const uint8_t *)tx, txn);
}

/* ---- state ------------------------------------------------------------------------------------- */
static const char *latch_name(uint8_t bit)
{
    switch (bit) {
    case L_ESTOP: return HAL_PSTR("ESTOP");
    case L_WDOG: return HAL_PSTR("WDOG");
    case L_FAULT: return HAL_PSTR("FAULT");
    default: return HAL_PSTR("RESET");
    }
}

static uint8_t latch_code(uint8_t bit)
{
    return bit == L_ESTOP ? 6 : bit == L_WDOG ? 7 : bit == L_FAULT ? 8 : 9;
}

static uint8_t first_latch(void)
{
    uint8_t bit;
    for (bit = L_ESTOP; bit <= L_RESET; bit = (uint8_t)(bit << 1))
        if (latches & bit) return bit;
    return 0;
}

static void tx_latches(uint8_t set)
{
    uint8_t bit, any = 0;
    for (bit = L_ESTOP; bit <= L_RESET; bit = (uint8_t)(bit << 1))
        if (set & bit) {
            if (any) tx_c(',');
            tx_P(latch_name(bit));
            any = 1;
        }
    if (!any) tx_c('-');
}

static int32_t dead_band(const struct fw_chan_cfg *c)
{
    int32_t d = c->speed / 400 > 1 ? c->speed / 400 : 1;
#ifdef HAL_DEAD_BAND /* a position sensor coarser than the speed's dead band (AVR: a 10-bit pot) */
    if (HAL_DEAD_BAND(c) > d) d = HAL_DEAD_BAND(c);
#endif
    return d;
}

static void chan_consts(struct chan_state *s, const struct fw_chan_cfg *c)
{
    int32_t band = c->speed / (1000 / P_BAND_MS), least = c->speed / 100;
    s->db = (uint16_t)dead_band(c);
    s->band = (uint16_t)(band < 1 ? 1 : band);
    s->duty_k = (255uL << 16) / s->band; /* a < band keeps a * duty_k below 255 * 65536 */
    s->lag_max = 2 * (c->speed / 20 + 1);
    s->least = (uint16_t)(least > 1 ? least : 1);
    s->spd_q = (uint16_t)(c->speed / 1000);
    s->spd_r = (uint16_t)(c->speed % 1000);
}

/* Channel ch's min and max alone (the entry's first two fields, all position() reads): the
 * tick and the moving mask copy these 8 bytes from flash instead of the whole entry, which on
 * the ATmega2560 was ~0.3 ms of each tick's 1.4 ms (24 channels). */
static void fw_limits(uint8_t ch, struct fw_chan_cfg *out)
{
    const uint8_t *p = (const uint8_t *)&chan_cfg[ch < FW_NCH ? ch : 0];
    uint8_t *q = (uint8_t *)out;
#ifdef HAL_PGM_COPY
    HAL_PGM_COPY(q, p, 2 * sizeof(int32_t));
#else
    uint8_t i;
    for (i = 0; i < 2 * sizeof(int32_t); i++)
        q[i] = HAL_PGM_BYTE(p + i);
#endif
}

static int32_t position(uint8_t i, const struct fw_chan_cfg *c)
{
    return clamp(hal_position(i), c->min, c->max);
}

static uint64_t moving_mask(void)
{
    uint64_t m = 0, bit = 1; /* (a 64-bit shift by a variable count is a library call on an AVR) */
    uint8_t i;
    struct fw_chan_cfg c;
    for (i = 0; i < FW_NCH; i++, bit <<= 1) {
        int32_t d;
        fw_limits(i, &c);
        d = chan[i].target - position(i, &c);
        if (chan[i].setpoint != chan[i].target || d > chan[i].db || -d > chan[i].db)
            m |= bit;
    }
    return m;
}

uint64_t fw_driven_mask(void) { return moving_mask(); }

static const char *state_name(void)
{
    uint8_t l = first_latch();
    if (l) return latch_name(l);
    return moving_mask() ? HAL_PSTR("MOVING") : HAL_PSTR("READY");
}

static void persist(void)
{
    struct fw_persist p;
    memset(&p, 0, sizeof p);
    p.magic = FW_PERSIST_MAGIC;
    p.boot = boot;
    p.estops = estops;
    p.estop = (latches & L_ESTOP) ? 1 : 0;
    p.check = crc16_ccitt((const uint8_t *)&p, (uint16_t)offsetof(struct fw_persist, check));
    hal_persist_save(&p);
}

static void hold_all(void)
{
    uint8_t i;
    struct fw_chan_cfg c;
    for (i = 0; i < FW_NCH; i++) {
        fw_limits(i, &c);
        chan[i].target = chan[i].setpoint = position(i, &c);
        chan[i].rem = 0;
        chan[i].released = 0;
        chan[i].driving = 0;
        hal_stop(i, 0);
    }
}

static void set_target(uint8_t i, int32_t v)
{
    struct fw_chan_cfg c;
    int32_t p, lag;
    fw_channel(i, &c);
    v = clamp(v, c.min, c.max); /* checked by the caller already; never act out of range */
    p = position(i, &c);
    lag = chan[i].setpoint - p;
    /* a setpoint far from the actuator (it was held back) restarts from where it stands */
    if (chan[i].released || lag > chan[i].lag_max || -lag > chan[i].lag_max) {
        chan[i].setpoint = p;
        chan[i].rem = 0;
    }
    chan[i].released = 0;
    chan[i].target = v;
}

static void latch_estop(uint8_t count)
{
    uint8_t changed = !(latches & L_ESTOP) || count;
    latches |= L_ESTOP;
    hold_all();
    if (count && estops < 0xFFFFFFFFu) estops++;
    if (changed) persist(); /* a repeat from the cache changes nothing to keep (EEPROM wear) */
}

/* ---- the reply cache (revision 2) -------------------------------------------------------------- */
static void cache_clear(void)
{
    uint8_t i;
    for (i = 0; i < CACHE_N; i++) cache[i].used = 0;
}

static struct cache_entry *cache_find(uint16_t id, uint16_t crc)
{
    uint8_t i;
    for (i = 0; i < CACHE_N; i++)
        if (cache[i].used && cache[i].id == id && cache[i].crc == crc) return &cache[i];
    return 0;
}

static void cache_store(uint16_t id, uint16_t crc)
{
    struct cache_entry *e;
    if (txn > CACHE_REPLY) return;
    e = &cache[cache_next];
    cache_next = (uint8_t)((cache_next + 1) % CACHE_N);
    e->id = id;
    e->crc = crc;
    e->len = (uint8_t)txn;
    memcpy(e->reply, tx, txn);
    e->used = 1;
}

/* ---- replies ------------------------------------------------------------------------------------ */
static void reply_ok(void) { tx_begin(fr.id); tx_P(HAL_PSTR(" OK")); }

static void reply_err(uint8_t code, const char *name_P)
{
    tx_begin(fr.id);
    tx_P(HAL_PSTR(" ER "));
    tx_u32(code);
    tx_c(' ');
    tx_P(name_P);
}

static uint8_t count_is(uint16_t n)
{
    if (fr.argc == n) return 1;
    reply_err(2, HAL_PSTR("SYNTAX"));
    tx_P(HAL_PSTR(" expected-"));
    tx_u32(n);
    tx_P(HAL_PSTR("-arguments got-"));
    tx_u32(fr.argc);
    tx_end();
    return 0;
}

static uint8_t arg_int(uint16_t k, int32_t *v)
{
    uint8_t i;
    if (parse_int(fr.argv[k], v)) return 1;
    reply_err(2, HAL_PSTR("SYNTAX"));
    tx_P(HAL_PSTR(" not-an-integer:"));
    for (i = 0; i < 16 && fr.argv[k][i]; i++) tx_c(fr.argv[k][i]);
    tx_end();
    return 0;
}

static uint8_t refused_latched(void)
{
    uint8_t l = first_latch();
    if (!l) return 0;
    reply_err(latch_code(l), latch_name(l));
    tx_P(HAL_PSTR(" CLEAR-first"));
    tx_end();
    return 1;
}

static uint8_t arg_channel(uint16_t k, uint8_t *ch)
{
    int32_t v;
    if (!arg_int(k, &v)) return 0;
    if (v >= 0 && v < FW_NCH) { *ch = (uint8_t)v; return 1; }
    reply_err(5, HAL_PSTR("CHANNEL"));
    tx_P(HAL_PSTR(" ch="));
    tx_i32(v);
    tx_P(HAL_PSTR(" channels=0.."));
    tx_u32(FW_NCH - 1);
    tx_end();
    return 0;
}

static uint8_t in_range(uint8_t ch, int32_t v)
{
    struct fw_chan_cfg c;
    fw_channel(ch, &c);
    if (v >= c.min && v <= c.max) return 1;
    reply_err(4, HAL_PSTR("RANGE"));
    tx_P(HAL_PSTR(" ch="));
    tx_u32(ch);
    tx_P(HAL_PSTR(" value="));
    tx_i32(v);
    tx_P(HAL_PSTR(" min="));
    tx_i32(c.min);
    tx_P(HAL_PSTR(" max="));
    tx_i32(c.max);
    tx_end();
    return 0;
}

static void tx_time(void)
{
    tx_P(HAL_PSTR(" t="));
    tx_u32(now_ms - boot_ms);
}

/* ---- verbs -------------------------------------------------------------------------------------- */
static void v_hello(void)
{
    if (!count_is(0)) return;
    cache_clear(); /* a new session never gets an old session's reply */
    reply_ok();
    tx_P(HAL_PSTR(" proto=1 rev=2 robot=")); /* revision 2: conditional CLEAR, STALE, reply cache */
    tx_P(HAL_PSTR(FW_ROBOT));
    tx_P(HAL_PSTR(" ch="));
    tx_u32(FW_NCH);
    tx_P(HAL_PSTR(" fw="));
    tx_P(HAL_PSTR(HAL_FW_NAME));
    tx_P(HAL_PSTR(" sn="));
    tx_P(HAL_PSTR(FW_SERIAL));
    tx_P(HAL_PSTR(" boot="));
    tx_u32(boot);
    tx_P(HAL_PSTR(" wd="));
    tx_u32(FW_WD_MS);
    tx_P(FW_WD_RELEASE ? HAL_PSTR(" wdmode=release") : HAL_PSTR(" wdmode=hold"));
    tx_P(HAL_PSTR(" maxlen=512"));
#if FW_IMU
    tx_P(HAL_PSTR(" imu=1"));
#endif
    tx_end();
}

static void v_chan(void)
{
    uint8_t ch;
    struct fw_chan_cfg c;
    if (!count_is(1) || !arg_channel(0, &ch)) return;
    fw_channel(ch, &c);
    reply_ok();
    tx_P(HAL_PSTR(" ch="));
    tx_u32(ch);
    tx_P(c.kind == FW_SPOOL ? HAL_PSTR(" kind=spool unit=cnt min=") : HAL_PSTR(" kind=lin unit=um min="));
    tx_i32(c.min);
    tx_P(HAL_PSTR(" max="));
    tx_i32(c.max);
    tx_P(HAL_PSTR(" speed="));
    tx_i32(c.speed);
    tx_P(c.len ? HAL_PSTR(" len=1") : HAL_PSTR(" len=0"));
    if (c.kind == FW_SPOOL) {
        tx_P(HAL_PSTR(" cpr="));
        tx_u32(c.cpr);
        tx_P(HAL_PSTR(" rad="));
        tx_u32(c.rad);
        tx_P(HAL_PSTR(" zero="));
        tx_u32(c.zero);
    }
    c.edge[FW_EDGE_LEN - 1] = '\0';
    if (c.edge[0]) {
        tx_P(HAL_PSTR(" edge="));
        tx_s(c.edge);
    }
    tx_end();
}

static void v_set(void)
{
    uint8_t ch;
    int32_t v;
    if (!count_is(2) || refused_latched() || !arg_channel(0, &ch) || !arg_int(1, &v) || !in_range(ch, v))
        return;
    set_target(ch, v);
    reply_ok();
    tx_end();
}

static void v_setall(void)
{
    int32_t v[FW_NCH];
    uint8_t i;
    if (!count_is(FW_NCH) || refused_latched()) return;
    for (i = 0; i < FW_NCH; i++)
        if (!arg_int(i, &v[i])) return;
    for (i = 0; i < FW_NCH; i++)
        if (!in_range(i, v[i])) return; /* all or nothing */
    for (i = 0; i < FW_NCH; i++) set_target(i, v[i]);
    reply_ok();
    tx_end();
}

static void v_hold(void)
{
    if (!count_is(0)) return;
    hold_all();
    reply_ok();
    tx_end();
}

static void tx_positions(void)
{
    uint8_t i;
    struct fw_chan_cfg c;
    for (i = 0; i < FW_NCH; i++) {
        fw_channel(i, &c);
        tx_c(' ');
        tx_i32(position(i, &c));
    }
}

static void v_pos(void)
{
    if (!count_is(0)) return;
    reply_ok();
    tx_time();
    tx_positions();
    tx_end();
}

static void v_len(void)
{
    uint8_t i;
    struct fw_chan_cfg c;
    if (!count_is(0)) return;
    reply_ok();
    tx_time();
    for (i = 0; i < FW_NCH; i++) {
        int32_t v;
        fw_channel(i, &c);
        v = c.len ? hal_edge_length(i) : HAL_NO_VALUE;
        tx_c(' ');
        if (v == HAL_NO_VALUE) tx_c('-');
        else tx_i32(v);
    }
    tx_end();
}

static void v_cur(void)
{
    uint8_t i;
    if (!count_is(0)) return;
    reply_ok();
    tx_time();
    for (i = 0; i < FW_NCH; i++) {
        tx_c(' ');
        tx_i32(hal_current(i));
    }
    tx_end();
}

#if FW_IMU
static void v_imu(void)
{
    int32_t v[7];
    uint8_t i;
    if (!count_is(0)) return;
    if (!hal_imu(v)) {
        reply_err(10, HAL_PSTR("INTERNAL"));
        tx_P(HAL_PSTR(" no-imu-reading"));
        tx_end();
        return;
    }
    reply_ok();
    tx_time();
    for (i = 0; i < 7; i++) {
        tx_c(' ');
        tx_i32(v[i]);
    }
    tx_end();
}
#endif

static void v_stat(void)
{
    struct hal_ground g;
    if (!count_is(0)) return;
    reply_ok();
    tx_time();
    tx_P(HAL_PSTR(" st="));
    tx_P(state_name());
    tx_P(HAL_PSTR(" latch="));
    tx_latches(latches);
    tx_P(HAL_PSTR(" mv="));
    tx_hex(moving_mask());
    tx_P(HAL_PSTR(" flt="));
    tx_hex(flt);
    tx_P(HAL_PSTR(" boot="));
    tx_u32(boot);
    tx_P(HAL_PSTR(" bad="));
    tx_u32(bad);
    tx_P(HAL_PSTR(" estops="));
    tx_u32(estops);
    memset(&g, 0, sizeof g);
    if (hal_ground(&g)) {
        uint8_t i, n = g.n < HAL_GNDH_MAX ? g.n : HAL_GNDH_MAX;
        tx_P(HAL_PSTR(" gnd="));
        tx_hex(g.gnd);
        tx_P(HAL_PSTR(" gndh="));
        tx_u32(g.count);
        tx_c(':');
        if (!n) tx_c('-');
        for (i = 0; i < n; i++) {
            if (i) tx_c(',');
            tx_hex(g.hist[i]);
        }
    }
    tx_end();
}

static void v_ping(void)
{
    if (!count_is(0)) return;
    reply_ok();
    tx_end();
}

static void v_estop(uint8_t count)
{
    latch_estop(count); /* a stop is never refused for its syntax */
    reply_ok();
    if (fr.argc) {
        tx_P(HAL_PSTR(" ignored="));
        tx_u32(fr.argc);
    }
    tx_end();
}

static uint8_t v_clear(void) /* 1 if it cleared (the cache is then emptied) */
{
    uint8_t named = 0, before;
    uint32_t count;
    if (fr.argc == 0) { /* unconditional: a person's decision */
        uint8_t had_estop = latches & L_ESTOP;
        latches = 0;
        flt = 0;
        if (had_estop) persist(); /* nothing else of it is stored (EEPROM wear) */
        reply_ok();
        tx_end();
        return 1;
    }
    if (fr.argc != 2) {
        reply_err(2, HAL_PSTR("SYNTAX"));
        tx_P(HAL_PSTR(" expected-0-or-2-arguments got-")); /* as the Python firmware words it */
        tx_u32(fr.argc);
        tx_end();
        return 0;
    }
    { /* <latches>: a non-empty comma-separated subset of ESTOP,WDOG,FAULT,RESET */
        char name[8];
        const char *p = fr.argv[0];
        for (;;) {
            uint16_t k = 0; /* a token may be 500 bytes: never wraps */
            uint8_t bit, found = 0;
            while (*p && *p != ',') {
                if (k < sizeof name - 1) name[k] = *p;
                k++;
                p++;
            }
            if (k < sizeof name) {
                name[k] = '\0';
                for (bit = L_ESTOP; bit <= L_RESET; bit = (uint8_t)(bit << 1))
                    if (eq_P(name, latch_name(bit))) { named |= bit; found = 1; }
            }
            if (!found) {
                uint8_t i;
                reply_err(2, HAL_PSTR("SYNTAX"));
                tx_P(HAL_PSTR(" not-latches:"));
                for (i = 0; i < 32 && fr.argv[0][i]; i++) tx_c(fr.argv[0][i]);
                tx_P(HAL_PSTR(" allowed:ESTOP,WDOG,FAULT,RESET"));
                tx_end();
                return 0;
            }
            if (!*p) break;
            p++; /* the comma; an empty name after it is refused above */
        }
    }
    if (!parse_count(fr.argv[1], &count)) {
        uint8_t i;
        reply_err(2, HAL_PSTR("SYNTAX"));
        tx_P(HAL_PSTR(" not-a-count:"));
        for (i = 0; i < 16 && fr.argv[1][i]; i++) tx_c(fr.argv[1][i]);
        tx_P(HAL_PSTR(" allowed:0..4294967295"));
        tx_end();
        return 0;
    }
    if (count != estops) {
        reply_err(12, HAL_PSTR("STALE"));
        tx_P(HAL_PSTR(" estops="));
        tx_u32(estops);
        tx_P(HAL_PSTR(" latch="));
        tx_latches(latches);
        tx_end();
        return 0;
    }
    before = latches;
    latches &= (uint8_t)~named;
    if (named & L_FAULT) flt = 0;
    if (named & L_ESTOP & before) persist();
    reply_ok();
    tx_P(HAL_PSTR(" latch="));
    tx_latches(latches);
    tx_end();
    return 1;
}

static void v_telem(void)
{
    int32_t v;
    if (!count_is(1) || !arg_int(0, &v)) return;
    if (v != 0 && (v < (int32_t)TEL_MIN || v > (int32_t)TEL_MAX)) {
        reply_err(4, HAL_PSTR("RANGE"));
        tx_P(HAL_PSTR(" value="));
        tx_i32(v);
        tx_P(HAL_PSTR(" min=20 max=60000"));
        tx_end();
        return;
    }
    tel_period = (uint32_t)v;
    tel_next = now_ms + tel_period;
    reply_ok();
    tx_end();
}

static void v_bye(void)
{
    if (!count_is(0)) return;
    wd_armed = 0; /* until the next valid frame */
    reply_ok();
    tx_end();
}

/* ---- frames in ------------------------------------------------------------------------------------ */
static void bad_frame(const char *reason_P)
{
    uint32_t add;
    if (bad < 0xFFFFFFFFu) bad++;
    add = (now_ms - tok_ms) > 1000u ? 1000u * BAD_RATE : (now_ms - tok_ms) * BAD_RATE;
    tokens = tokens + add > BAD_TOKEN * BAD_BURST ? BAD_TOKEN * BAD_BURST : tokens + add;
    tok_ms = now_ms;
    if (tokens < BAD_TOKEN) {
        if (suppressed < 0xFFFFFFFFu) suppressed++;
        return;
    }
    tokens -= BAD_TOKEN;
    tx_begin(0);
    tx_P(HAL_PSTR(" ER 1 BADFRAME "));
    tx_P(reason_P);
    if (suppressed) {
        tx_P(HAL_PSTR(" suppressed="));
        tx_u32(suppressed);
        suppressed = 0;
    }
    tx_end();
}

#define VERB(s) eq_P(fr.verb, HAL_PSTR(s))

static void handle_frame(void)
{
    uint8_t is_estop = VERB("ESTOP"), cacheable;
    struct cache_entry *hit;

    if (!fr.checked && !is_estop) {
        bad_frame(HAL_PSTR("no-checksum")); /* only ESTOP works without a checksum */
        return;
    }
    last_rx = now_ms; /* every valid frame feeds (and arms) the watchdog */
    wd_armed = 1;
    if (fr.id == 0) {
        tx_begin(0);
        tx_P(HAL_PSTR(" ER 2 SYNTAX id-0-is-the-firmware's"));
        tx_end();
        return;
    }
    cacheable = fr.checked && (is_estop || VERB("SET") || VERB("SETALL") || VERB("HOLD") || VERB("CLEAR") ||
                               VERB("TELEM") || VERB("BYE"));
    if (cacheable && (hit = cache_find(fr.id, fr.crc)) != 0) {
        if (is_estop) latch_estop(0); /* a repeated ESTOP still stops and latches, counted once */
        hal_uart_write((const uint8_t *)hit->reply, hit->len);
        return;
    }
    if (is_estop) v_estop(1); /* every stop not answered from the cache is counted */
    else if (VERB("HELLO")) v_hello();
    else if (VERB("CHAN")) v_chan();
    else if (VERB("SET")) v_set();
    else if (VERB("SETALL")) v_setall();
    else if (VERB("HOLD")) v_hold();
    else if (VERB("POS")) v_pos();
    else if (VERB("LEN")) v_len();
    else if (VERB("CUR")) v_cur();
#if FW_IMU
    else if (VERB("IMU")) v_imu();
#endif
    else if (VERB("STAT")) v_stat();
    else if (VERB("PING")) v_ping();
    else if (VERB("CLEAR")) { if (v_clear()) cache_clear(); }
    else if (VERB("TELEM")) v_telem();
    else if (VERB("BYE")) { v_bye(); cache_clear(); }
    else {
        reply_err(3, HAL_PSTR("UNKNOWN"));
        tx_c(' ');
        tx_s(fr.verb);
        tx_end();
    }
    if (cacheable) cache_store(fr.id, fr.crc);
}

void fw_rx(const uint8_t *buf, uint16_t n)
{
    uint16_t i;
    now_ms = hal_ms();
    for (i = 0; i < n; i++) {
        enum frame_event ev = frame_push(&dec, buf[i], &fr);
        if (ev == FRAME_BAD) bad_frame(fr.reason);
        else if (ev == FRAME_OK) handle_frame();
    }
}

/* ---- timed behaviour -------------------------------------------------------------------------------- */
static void event_begin(const char *what_P)
{
    tx_begin(0);
    tx_P(what_P);
    tx_time();
}

void fw_tick(void)
{
    uint32_t dt;
    uint64_t stalled = 0;
    uint8_t i, first = 0xFF;
    struct fw_chan_cfg c;

    now_ms = hal_ms();
    dt = now_ms - last_tick;
    if (dt > MAX_DT_MS) dt = MAX_DT_MS;
    last_tick = now_ms;

    for (i = 0; i < FW_NCH; i++) {
        struct chan_state *s = &chan[i];
        int32_t pos, err, db, band;
        fw_limits(i, &c);
        pos = position(i, &c);
        db = s->db;
        if (s->released) { /* unpowered: the string pays out; nothing to control */
            hal_stop(i, 1);
            s->driving = 0;
            s->ref_pos = pos;
            s->ref_ms = now_ms;
            continue;
        }
        if (s->setpoint != s->target) { /* the speed limit: the setpoint ramps at `speed` */
            /* step = (speed * dt + rem) / 1000, rem = its remainder, as speed = 1000 q + r:
             * no division in the usual tick (dt of a few ms) */
            uint32_t acc = (uint32_t)s->spd_r * dt + s->rem, step = (uint32_t)s->spd_q * dt;
            int32_t gap = s->target - s->setpoint;
            if (acc >= 2000u) { uint32_t k = acc / 1000u; step += k; acc -= k * 1000u; }
            else if (acc >= 1000u) { step += 1u; acc -= 1000u; }
            s->rem = (uint16_t)acc;
            if ((gap >= 0 ? (uint32_t)gap : (uint32_t)-gap) <= step) { s->setpoint = s->target; s->rem = 0; }
            else s->setpoint += gap > 0 ? (int32_t)step : -(int32_t)step;
        }
        err = s->setpoint - pos;
        if (err > db || -err > db) { /* proportional with a dead band and a least duty */
            uint32_t a = (uint32_t)(err > 0 ? err : -err), pwm;
            band = s->band;
            pwm = a >= (uint32_t)band ? 255u : (uint32_t)((a * s->duty_k) >> 16);
            if (pwm < PWM_MIN) pwm = PWM_MIN;
            hal_drive(i, (uint8_t)pwm, err > 0);
            if (!s->driving) { s->ref_pos = pos; s->ref_ms = now_ms; }
            s->driving = 1;
            /* stall: driven for FW_STALL_MS without progress of 1/100 s of travel */
            {
                int32_t moved = pos - s->ref_pos, least = s->least;
                if (moved >= least || -moved >= least) { s->ref_pos = pos; s->ref_ms = now_ms; }
                else if (now_ms - s->ref_ms >= FW_STALL_MS) {
                    stalled |= (uint64_t)1 << i;
                    if (first == 0xFF) first = i;
                }
            }
        } else {
            if (s->driving) hal_stop(i, 0);
            s->driving = 0;
            s->ref_pos = pos;
            s->ref_ms = now_ms;
        }
    }
    if (stalled) {
        flt |= stalled;
        latches |= L_FAULT;
        hold_all();
        event_begin(HAL_PSTR(" EV STALL"));
        tx_P(HAL_PSTR(" ch="));
        tx_u32(first);
        tx_P(HAL_PSTR(" flt="));
        tx_hex(flt);
        tx_end();
    }
    if (wd_armed && !(latches & L_WDOG) && now_ms - last_rx >= FW_WD_MS) {
        latches |= L_WDOG;
        hold_all();
#if FW_WD_RELEASE
        for (i = 0; i < FW_NCH; i++) {
            fw_channel(i, &c);
            if (c.kind == FW_SPOOL) {
                chan[i].released = 1;
                chan[i].target = chan[i].setpoint = c.max; /* pays out to its longest */
            }
        }
#endif
        event_begin(HAL_PSTR(" EV WDOG"));
        tx_P(HAL_PSTR(" quiet="));
        tx_u32(now_ms - last_rx);
        tx_P(FW_WD_RELEASE ? HAL_PSTR(" action=release") : HAL_PSTR(" action=hold"));
        tx_end();
    }
    if (tel_period && due(now_ms, tel_next)) { /* late: one frame, not a backlog */
        uint32_t behind = (now_ms - tel_next) / tel_period;
        tel_next += (behind + 1u) * tel_period;
        event_begin(HAL_PSTR(" TEL"));
        tx_P(HAL_PSTR(" st="));
        tx_P(state_name());
        tx_P(HAL_PSTR(" mv="));
        tx_hex(moving_mask());
        tx_positions();
        tx_end();
    }
}

void fw_init(void)
{
    struct fw_persist p;
    uint8_t i;
    struct fw_chan_cfg c;

    now_ms = last_tick = boot_ms = tok_ms = hal_ms();
    frame_init(&dec);
    memset(&p, 0, sizeof p);
    boot = estops = 0;
    latches = L_RESET; /* motion waits until the host has seen the firmware is new */
    if (hal_persist_load(&p)) {
        if (p.magic == FW_PERSIST_MAGIC &&
            p.check == crc16_ccitt((const uint8_t *)&p, (uint16_t)offsetof(struct fw_persist, check))) {
            boot = p.boot;
            estops = p.estops;
            if (p.estop) latches |= L_ESTOP; /* an emergency stop survives a reset */
        } else {
            latches |= L_ESTOP; /* a damaged record may have held a stop: fail safe, a person clears */
        }
    }
    if (boot < 0xFFFFFFFFu) boot++;
    flt = 0;
    bad = 0;
    wd_armed = 0;
    tel_period = 0;
    tokens = BAD_TOKEN * BAD_BURST;
    suppressed = 0;
    cache_clear();
    cache_next = 0;
    for (i = 0; i < FW_NCH; i++) {
        fw_channel(i, &c);
        memset(&chan[i], 0, sizeof chan[i]);
        chan_consts(&chan[i], &c);
    }
    hold_all();
    persist();
    tx_begin(0);
    tx_P(HAL_PSTR(" EV BOOT boot="));
    tx_u32(boot);
    tx_P(HAL_PSTR(" fw="));
    tx_P(HAL_PSTR(HAL_FW_NAME));
    tx_end();
}
