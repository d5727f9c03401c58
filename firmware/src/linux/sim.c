/* linux/sim.c: the native target's simulated hardware and its plant-link client.
 *
 * Motors: each channel integrates towards its driven direction at the channel's speed times
 * the duty (pwm/255), in milli-units; a jammed channel (the plant's `jam` mask, or --jam)
 * makes no progress; a released spool pays out at its speed to its longest.
 * Sensors: the latest SENSE reply of the plant (SPEC "The plant link v1"), or without a
 * plant the stand-in: each edge's length is its actuator's (lin: the position in um; spool:
 * zero + 2 pi rad counts / cpr), currents 20 mA idle and 200 mA more while driven, an IMU
 * at rest upright, no ground sensors.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include "linux.h"

#define SENSE_MS 10        /* SENSE period: the plant link asks for at least every 20 ms */
#define PLANT_LINE 8192    /* the plant link's line limit */
#define HELLO_TIMEOUT_MS 120000 /* a plant may compile its solver before it answers */

struct motor {
    int64_t pos_mu; /* position, milli-units */
    uint8_t pwm, dir, release;
};

static struct motor motor[FW_NCH];
static struct fw_chan_cfg cfg[FW_NCH];
static uint32_t last_ms;
static uint64_t jam_mask;

/* the plant's latest sensor values */
static int plant = -1;
static uint8_t plant_imu, plant_gnd, in_flight;
static uint32_t sent_ms;
static int32_t len_um[FW_NCH], cur_ma[FW_NCH], imu_v[7];
static uint8_t imu_ok;
static struct hal_ground ground;
static char rx[PLANT_LINE + 1];
static size_t rx_n;
static unsigned long bad_replies;

void sim_init(uint64_t jam)
{
    uint8_t i;
    jam_mask = jam;
    for (i = 0; i < FW_NCH; i++) {
        fw_channel(i, &cfg[i]);
        motor[i].pos_mu = (int64_t)cfg[i].start * 1000;
        motor[i].pwm = 0;
        motor[i].release = 0;
        len_um[i] = HAL_NO_VALUE;
        cur_ma[i] = 0;
    }
    last_ms = hal_ms();
}

void sim_step(void)
{
    uint32_t now = hal_ms(), dt = now - last_ms;
    uint8_t i;
    if (dt > 1000) dt = 1000;
    last_ms = now;
    if (!dt) return;
    for (i = 0; i < FW_NCH; i++) {
        struct motor *m = &motor[i];
        int64_t lo = (int64_t)cfg[i].min * 1000, hi = (int64_t)cfg[i].max * 1000;
        if (jam_mask >> i & 1) continue; /* jammed: no progress */
        if (m->release && cfg[i].kind == FW_SPOOL)
            m->pos_mu += (int64_t)cfg[i].speed * dt; /* unpowered: pays out */
        else if (m->pwm)
            m->pos_mu += (m->dir ? 1 : -1) * (int64_t)cfg[i].speed * m->pwm * dt / 255;
        if (m->pos_mu < lo) m->pos_mu = lo; /* the actuator's mechanical ends */
        if (m->pos_mu > hi) m->pos_mu = hi;
    }
}

int32_t hal_position(uint8_t ch)
{
    if (ch >= FW_NCH) return 0;
    return (int32_t)((motor[ch].pos_mu + (motor[ch].pos_mu >= 0 ? 500 : -500)) / 1000);
}

void hal_drive(uint8_t ch, uint8_t pwm, uint8_t dir)
{
    if (ch >= FW_NCH) return;
    motor[ch].pwm = pwm;
    motor[ch].dir = dir ? 1 : 0;
    motor[ch].release = 0;
}

void hal_stop(uint8_t ch, uint8_t release)
{
    if (ch >= FW_NCH) return;
    motor[ch].pwm = 0;
    motor[ch].release = release ? 1 : 0;
}

static int32_t standin_length(uint8_t ch)
{
    int32_t p = hal_position(ch);
    if (cfg[ch].kind == FW_LIN) return p;
    /* zero + 2 pi rad p / cpr, um (2 pi to 9 digits) */
    return (int32_t)cfg[ch].zero + (int32_t)((int64_t)p * 6283185307LL * cfg[ch].rad / ((int64_t)cfg[ch].cpr * 1000000000LL));
}

int32_t hal_edge_length(uint8_t ch)
{
    if (ch >= FW_NCH) return HAL_NO_VALUE;
    return plant >= 0 ? len_um[ch] : standin_length(ch);
}

int32_t hal_current(uint8_t ch)
{
    if (ch >= FW_NCH) return 0;
    if (plant >= 0) return cur_ma[ch];
    return motor[ch].pwm ? 220 : 20;
}

uint8_t hal_imu(int32_t out[7])
{
    uint8_t i;
    if (plant < 0) { /* at rest, upright: identity orientation, 9810 mm/s^2 up */
        static const int32_t rest[7] = {1000000, 0, 0, 0, 0, 0, 9810};
        for (i = 0; i < 7; i++) out[i] = rest[i];
        return 1;
    }
    if (!plant_imu || !imu_ok) return 0;
    for (i = 0; i < 7; i++) out[i] = imu_v[i];
    return 1;
}

uint8_t hal_ground(struct hal_ground *g)
{
    if (plant < 0 || !plant_gnd) return 0;
    *g = ground;
    return 1;
}

/* ---- the plant link ----------------------------------------------------------------------------- */
int plant_fd(void) { return plant; }

static void send_line(const char *s, size_t n)
{
    while (n) {
        ssize_t k = write(plant, s, n);
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) {
            fprintf(stderr, "tenslab-fw: plant link: write failed: %s\n", strerror(errno));
            exit(3);
        }
        s += k;
        n -= (size_t)k;
    }
}

static int parse_i32(const char *s, char **end, int32_t *v)
{
    long long x;
    errno = 0;
    x = strtoll(s, end, 10);
    if (errno || *end == s || x < -2147483647LL || x > 2147483647LL) return 0;
    *v = (int32_t)x;
    return 1;
}

static int parse_hex(const char *s, char **end, uint64_t *v)
{
    if (!((*s >= '0' && *s <= '9') || (*s >= 'a' && *s <= 'f') || (*s >= 'A' && *s <= 'F'))) return 0;
    errno = 0;
    *v = strtoull(s, end, 16);
    return !errno && *end != s && *end - s <= 16;
}

/* "a,b,c" of exactly n integers (or '-' where allowed) */
static int parse_list(const char *s, int32_t *out, int n, int dash)
{
    int i;
    char *end;
    for (i = 0; i < n; i++) {
        if (dash && s[0] == '-' && (s[1] == ',' || s[1] == '\0')) {
            out[i] = HAL_NO_VALUE;
            end = (char *)s + 1;
        } else if (!parse_i32(s, &end, &out[i])) {
            return 0;
        }
        if (i < n - 1) {
            if (*end != ',') return 0;
            s = end + 1;
        } else if (*end != '\0') {
            return 0;
        }
    }
    return 1;
}

static int parse_gndh(const char *s, struct hal_ground *g)
{
    char *end;
    unsigned long long count;
    errno = 0;
    count = strtoull(s, &end, 10);
    if (errno || end == s || *end != ':' || count > 0xFFFFFFFFull) return 0;
    g->count = (uint32_t)count;
    g->n = 0;
    s = end + 1;
    if (!strcmp(s, "-")) return 1;
    for (;;) {
        uint64_t m;
        if (g->n >= HAL_GNDH_MAX || !parse_hex(s, &end, &m)) return 0;
        g->hist[g->n++] = m;
        if (*end == '\0') return 1;
        if (*end != ',') return 0;
        s = end + 1;
    }
}

/* "OK len=... cur=... jam=... [imu=...] [gnd=... gndh=...]": all or nothing */
static void take_sense(char *line)
{
    int32_t l[FW_NCH], c[FW_NCH], v[7];
    uint64_t jam = 0, gnd = 0;
    struct hal_ground g;
    int have_len = 0, have_cur = 0, have_jam = 0, have_imu = 0, have_gnd = 0, have_gndh = 0;
    char *tok, *save = NULL, *end;

    memset(&g, 0, sizeof g);
    tok = strtok_r(line, " ", &save);
    if (!tok || strcmp(tok, "OK")) goto bad;
    while ((tok = strtok_r(NULL, " ", &save)) != NULL) {
        if (!strncmp(tok, "len=", 4)) have_len = parse_list(tok + 4, l, FW_NCH, 1);
        else if (!strncmp(tok, "cur=", 4)) have_cur = parse_list(tok + 4, c, FW_NCH, 0);
        else if (!strncmp(tok, "jam=", 4)) have_jam = parse_hex(tok + 4, &end, &jam) && !*end;
        else if (!strncmp(tok, "imu=", 4)) have_imu = parse_list(tok + 4, v, 7, 0);
        else if (!strncmp(tok, "gnd=", 4)) have_gnd = parse_hex(tok + 4, &end, &gnd) && !*end;
        else if (!strncmp(tok, "gndh=", 5)) have_gndh = parse_gndh(tok + 5, &g);
    }
    if (!have_len || !have_cur || !have_jam || (have_gnd != have_gndh)) goto bad;
    memcpy(len_um, l, sizeof l);
    memcpy(cur_ma, c, sizeof c);
    jam_mask = FW_NCH < 64 ? jam & (((uint64_t)1 << FW_NCH) - 1) : jam;
    if (have_imu) {
        memcpy(imu_v, v, sizeof v);
        imu_ok = 1;
    }
    if (have_gnd) {
        g.gnd = gnd;
        ground = g;
    }
    return;
bad:
    if (!bad_replies++) fprintf(stderr, "tenslab-fw: plant link: malformed SENSE reply (keeping the last values)\n");
}

static void send_sense(void)
{
    char line[64 + 12 * FW_NCH]; /* "SENSE t mv" + 48 x " -2147483648" */
    int n;
    uint8_t i;
    sent_ms = hal_ms();
    n = snprintf(line, sizeof line, "SENSE %lu %llx", (unsigned long)sent_ms, (unsigned long long)fw_driven_mask());
    for (i = 0; i < FW_NCH; i++) n += snprintf(line + n, sizeof line - (size_t)n, " %ld", (long)hal_position(i));
    line[n++] = '\n';
    send_line(line, (size_t)n);
    in_flight = 1;
}

/* read what there is; each complete line is one reply, in order */
static void take_lines(int hello)
{
    ssize_t k = read(plant, rx + rx_n, PLANT_LINE - rx_n);
    char *nl;
    if (k == 0 || (k < 0 && errno != EINTR && errno != EAGAIN)) {
        fprintf(stderr, "tenslab-fw: plant link closed\n");
        exit(3);
    }
    if (k < 0) return;
    rx_n += (size_t)k;
    rx[rx_n] = '\0';
    while ((nl = memchr(rx, '\n', rx_n)) != NULL) {
        size_t used = (size_t)(nl - rx) + 1;
        *nl = '\0';
        if (hello) {
            char *p;
            if (strncmp(rx, "OK", 2)) {
                fprintf(stderr, "tenslab-fw: plant refused: %s\n", rx);
                exit(3);
            }
            p = strstr(rx, " imu=");
            plant_imu = p && p[5] == '1';
            p = strstr(rx, " gnd=");
            plant_gnd = p && p[5] == '1';
            hello = 0;
        } else {
            take_sense(rx);
        }
        in_flight = 0;
        memmove(rx, rx + used, rx_n - used);
        rx_n -= used;
    }
    if (rx_n >= PLANT_LINE) {
        fprintf(stderr, "tenslab-fw: plant link: a line longer than %d bytes\n", PLANT_LINE);
        exit(3);
    }
}

static void wait_reply(int hello)
{
    uint32_t t0 = hal_ms();
    in_flight = 1;
    while (in_flight) {
        struct pollfd p = {plant, POLLIN, 0};
        if (linux_stopping()) exit(0); /* SIGTERM while the plant is still thinking */
        if (hal_ms() - t0 > HELLO_TIMEOUT_MS) {
            fprintf(stderr, "tenslab-fw: plant link: no reply in %d s\n", HELLO_TIMEOUT_MS / 1000);
            exit(3);
        }
        if (poll(&p, 1, 100) > 0) take_lines(hello);
    }
}

void plant_open(const char *path)
{
    struct sockaddr_un addr;
    char line[128];
    int n;
    memset(&addr, 0, sizeof addr);
    addr.sun_family = AF_UNIX;
    if (strlen(path) >= sizeof addr.sun_path) {
        fprintf(stderr, "tenslab-fw: --plant %s: a socket path is at most %zu bytes\n", path, sizeof addr.sun_path - 1);
        exit(2);
    }
    strcpy(addr.sun_path, path);
    plant = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (plant < 0 || connect(plant, (struct sockaddr *)&addr, sizeof addr) != 0) {
        fprintf(stderr, "tenslab-fw: --plant %s: %s\n", path, strerror(errno));
        exit(3);
    }
    n = snprintf(line, sizeof line, "HELLO robot=%s ch=%d\n", FW_ROBOT, FW_NCH);
    send_line(line, (size_t)n);
    wait_reply(1);
    send_sense();
    wait_reply(0);
}

void plant_read(void)
{
    if (plant >= 0) take_lines(0);
}

void plant_maybe_sense(void)
{
    if (plant >= 0 && !in_flight && hal_ms() - sent_ms >= SENSE_MS) send_sense();
}

void plant_close(void)
{
    if (plant < 0) return;
    if (write(plant, "BYE\n", 4) == 4) {
        struct pollfd p = {plant, POLLIN, 0};
        poll(&p, 1, 200); /* its OK, briefly; the plant closes */
    }
    close(plant);
    plant = -1;
}
