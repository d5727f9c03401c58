/* harness.c: runs tenslab's ATmega2560 image in simavr at real time, behind a pty of its own,
 * with the carrier board of src/avr/board.h modelled around it and the plant link of
 * docs/firmware.md as its sensors.
 *
 *   tenslab-avr-harness [--plant PATH] [--state PATH] [--robot NAME] [--fast] ELF
 *
 * First stdout line: `port: /dev/pts/N` (open it at 115200 8N1; the baud is the AVR's own).
 *
 *   host <-> UART0      a pty; host bytes are held until RXEN0 is set, then fed into UART0's input
 *                       while its 64-byte FIFO (the wire) has room: simavr times them at the baud.
 *   motors              EN pins (PORTA/C/L) and the DIR/COAST shift registers (SPI + latch on PB0)
 *                       in; each channel integrates its speed with a 30 ms lag, every 1 ms of AVR time.
 *   potentiometers      at each ADC conversion start, ADC0..2 are given the millivolts of the
 *                       channel the 74HC4051 select lines (PK0..2) pick.
 *   sensor board        UART1 frames (SB_SENSE, SB_ENC of board.h) at 1 Mbaud.
 *   plant               --plant PATH: the plant link v1 client (HELLO, SENSE every 20 ms of AVR
 *                       time, BYE); without it a stand-in plant reports the actuator lengths.
 *   EEPROM              --state PATH: loaded before reset, written back when it changes and at exit.
 *
 * Pacing: simulated time follows CLOCK_MONOTONIC (avr->cycle against the wall clock); --fast
 * runs unpaced (tests of the image only). A lag of up to 20 ms is caught up; a longer one (the
 * harness descheduled on a busy machine) is dropped, so host-side intervals are stretched,
 * never squeezed. How well it kept up goes to stderr as a `pacing` line: at exit for the run,
 * on SIGUSR1 for the time since the last SIGUSR1.
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <avr_adc.h>
#include <avr_eeprom.h>
#include <avr_ioport.h>
#include <avr_spi.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_io.h>

#include "board.h"
#include "fw.h" /* FW_ROBOT, FW_NCH, FW_CHANNELS: the robot header the image was built with */

static const struct fw_chan_cfg h_channels[FW_NCH] = { FW_CHANNELS };
uint64_t h_driven_mask(void);

DEFINE_FIFO(uint16_t, uart_fifo); /* the accessors of avr_uart.h's input FIFO */

#define EE_SIZE 4096
#define MAX_NCH 48

struct chan {
    struct fw_chan_cfg def;
    double pos;     /* unit (um or counts), the actuator's true position by its own sensor */
    double vel;     /* unit/s */
    int en, dir, coast;
    int jam;
};

static avr_t *avr;
static struct chan ch[MAX_NCH];
static int nch;
static int pty_master = -1, pty_slave = -1;
static avr_uart_t *uart0, *uart1;
static volatile sig_atomic_t stopping;

/* DIR/COAST shift registers */
static uint8_t sr_shift[6], sr_latched[6];

/* sensor board -> AVR UART1 queue */
static uint8_t sb_q[4096];
static unsigned sb_head, sb_tail;

/* host bytes waiting to enter UART0 */
static uint8_t host_q[4096];
static unsigned host_len, host_off;

/* plant link */
static int plant_fd = -1;
static char plant_in[16384];
static size_t plant_in_len;
static int plant_waiting;
static uint64_t last_sense_ms;
static int plant_imu, plant_gnd;

static const char *state_path;
static uint8_t ee_saved[EE_SIZE];

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "tenslab-avr-harness: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
    exit(2);
}

static uint64_t sim_ms(void) { return avr->cycle / (avr->frequency / 1000); }

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* ---- CRC-16/CCITT-FALSE ---------------------------------------------------------------- */
static uint16_t crc16(uint16_t crc, const uint8_t *p, size_t n)
{
    while (n--) {
        crc ^= (uint16_t)(*p++) << 8;
        for (int i = 0; i < 8; i++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

/* ---- UART plumbing --------------------------------------------------------------------- */
static avr_uart_t *find_uart(char name)
{
    for (avr_io_t *io = avr->io_port; io; io = io->next)
        if (io->kind && strcmp(io->kind, "uart") == 0 && ((avr_uart_t *)io)->name == name)
            return (avr_uart_t *)io;
    die("no UART%c in this MCU", name);
    return NULL;
}

static int uart_rx_enabled(avr_uart_t *u) { return avr_regbit_get(avr, u->rxen); }

static void uart_out0(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    uint8_t b = (uint8_t)value;
    if (pty_master >= 0 && write(pty_master, &b, 1) < 0) {
        /* nobody reading and the pty is full: the byte is lost, as on a wire */
    }
}

static avr_irq_t *in0, *in1, *spi_in, *adc_in[3];

static void feed_uarts(void)
{
    if (uart_rx_enabled(uart0))
        while (host_off < host_len && !uart_fifo_isfull(&uart0->input))
            avr_raise_irq(in0, host_q[host_off++]);
    if (host_off == host_len)
        host_off = host_len = 0;
    if (uart_rx_enabled(uart1))
        while (sb_tail != sb_head && !uart_fifo_isfull(&uart1->input)) {
            avr_raise_irq(in1, sb_q[sb_tail]);
            sb_tail = (sb_tail + 1) % sizeof sb_q;
        }
    else
        sb_tail = sb_head; /* a board talking to a receiver that is off: lost */
}

static void poll_pty(void)
{
    if (host_len == 0 && uart_rx_enabled(uart0)) {
        ssize_t n = read(pty_master, host_q, sizeof host_q);
        if (n > 0)
            host_len = (unsigned)n;
    }
}

/* ---- sensor board frames --------------------------------------------------------------- */
static void sb_put(const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        unsigned next = (sb_head + 1) % sizeof sb_q;
        if (next == sb_tail)
            return; /* queue full: drop (the AVR is not listening) */
        sb_q[sb_head] = p[i];
        sb_head = next;
    }
}

static void sb_frame(uint8_t type, const uint8_t *payload, uint8_t len)
{
    uint8_t hdr[4] = {SB_SYNC0, SB_SYNC1, type, len};
    uint16_t c = crc16(0xFFFF, hdr + 2, 2);
    c = crc16(c, payload, len);
    uint8_t tail[2] = {(uint8_t)c, (uint8_t)(c >> 8)};
    sb_put(hdr, 4);
    sb_put(payload, len);
    sb_put(tail, 2);
}

static uint8_t *put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
    return p + 4;
}

struct sense {
    int32_t len[MAX_NCH];
    int32_t cur[MAX_NCH];
    int have_imu;
    int32_t imu[7];
    int have_gnd;
    uint32_t gnd, gndn;
    int gndk;
    uint32_t gndh[8];
};

static void send_sense(const struct sense *s)
{
    uint8_t buf[SB_MAX_PAYLOAD], *p = buf;
    *p++ = (uint8_t)((s->have_imu ? SB_FLAG_IMU : 0) | (s->have_gnd ? SB_FLAG_GND : 0));
    *p++ = (uint8_t)nch;
    for (int i = 0; i < nch; i++)
        p = put32(p, (uint32_t)s->len[i]);
    for (int i = 0; i < nch; i++) {
        uint32_t c = s->cur[i] < 0 ? 0 : s->cur[i] > 65535 ? 65535 : (uint32_t)s->cur[i];
        *p++ = (uint8_t)c; *p++ = (uint8_t)(c >> 8);
    }
    if (s->have_imu)
        for (int i = 0; i < 7; i++)
            p = put32(p, (uint32_t)s->imu[i]);
    if (s->have_gnd) {
        p = put32(p, s->gnd);
        *p++ = (uint8_t)s->gndn; *p++ = (uint8_t)(s->gndn >> 8);
        *p++ = (uint8_t)s->gndk;
        for (int i = 0; i < s->gndk; i++)
            p = put32(p, s->gndh[i]);
    }
    sb_frame(SB_SENSE, buf, (uint8_t)(p - buf));
}

static void send_enc(void)
{
    uint8_t buf[SB_MAX_PAYLOAD], *p = buf;
    *p++ = (uint8_t)nch;
    for (int i = 0; i < nch; i++)
        p = put32(p, (uint32_t)(int32_t)(ch[i].def.kind == FW_SPOOL ? lround(ch[i].pos) : 0));
    sb_frame(SB_ENC, buf, (uint8_t)(p - buf));
}

/* ---- the stand-in plant ------------------------------------------------------------------ */
static double unit_to_um(const struct chan *c)
{
    if (c->def.kind == FW_SPOOL)
        return c->def.zero + c->pos * 2.0 * M_PI * c->def.rad / c->def.cpr;
    return c->pos;
}

static void standin_sense(void)
{
    struct sense s;
    memset(&s, 0, sizeof s);
    for (int i = 0; i < nch; i++) {
        s.len[i] = (int32_t)lround(unit_to_um(&ch[i]));
        s.cur[i] = fabs(ch[i].vel) > 0.01 * ch[i].def.speed ? 150 : 40;
    }
    if (FW_IMU) { /* at rest, level: the identity quaternion, 1 g up */
        s.have_imu = 1;
        s.imu[0] = 1000000;
        s.imu[6] = 9810;
    }
    send_sense(&s);
}

/* ---- the plant link client --------------------------------------------------------------- */
static void plant_send(const char *line)
{
    size_t n = strlen(line), off = 0;
    while (off < n) {
        ssize_t w = write(plant_fd, line + off, n - off);
        if (w < 0) {
            if (errno == EINTR || errno == EAGAIN) {
                struct pollfd pf = {plant_fd, POLLOUT, 0};
                poll(&pf, 1, 100);
                continue;
            }
            die("plant link: write: %s", strerror(errno));
        }
        off += (size_t)w;
    }
}

/* one reply line (blocking, for the handshake) */
static char *plant_read_line_blocking(double timeout_s)
{
    static char line[16384];
    double end = now_s() + timeout_s;
    for (;;) {
        char *nl = memchr(plant_in, '\n', plant_in_len);
        if (nl) {
            size_t n = (size_t)(nl - plant_in);
            memcpy(line, plant_in, n);
            line[n] = 0;
            memmove(plant_in, nl + 1, plant_in_len - n - 1);
            plant_in_len -= n + 1;
            return line;
        }
        double left = end - now_s();
        if (left <= 0)
            die("plant link: no reply in %.0f s", timeout_s);
        struct pollfd pf = {plant_fd, POLLIN, 0};
        poll(&pf, 1, (int)(left * 1000) + 1);
        ssize_t r = read(plant_fd, plant_in + plant_in_len, sizeof plant_in - plant_in_len);
        if (r == 0)
            die("plant link: the plant closed the connection");
        if (r > 0)
            plant_in_len += (size_t)r;
    }
}

static int field(const char *line, const char *key, const char **val)
{
    size_t k = strlen(key);
    for (const char *p = line; (p = strstr(p, key)); p++)
        if ((p == line || p[-1] == ' ') && p[k] == '=') {
            *val = p + k + 1;
            return 1;
        }
    return 0;
}

static void plant_connect(const char *path, const char *robot)
{
    struct sockaddr_un sa;
    memset(&sa, 0, sizeof sa);
    sa.sun_family = AF_UNIX;
    if (strlen(path) >= sizeof sa.sun_path)
        die("--plant %s: a socket path is at most %zu bytes", path, sizeof sa.sun_path - 1);
    strcpy(sa.sun_path, path);
    plant_fd = socket(AF_UNIX, SOCK_STREAM, 0);
    if (plant_fd < 0 || connect(plant_fd, (struct sockaddr *)&sa, sizeof sa) < 0)
        die("--plant %s: cannot connect: %s", path, strerror(errno));
    char hello[128];
    snprintf(hello, sizeof hello, "HELLO robot=%s ch=%d\n", robot, nch);
    plant_send(hello);
    char *r = plant_read_line_blocking(30.0);
    if (strncmp(r, "OK", 2) != 0) {
        fprintf(stderr, "tenslab-avr-harness: plant refused: %s\n", r);
        exit(2);
    }
    const char *v;
    plant_imu = field(r, "imu", &v) && *v == '1';
    plant_gnd = field(r, "gnd", &v) && *v == '1';
    fcntl(plant_fd, F_SETFL, fcntl(plant_fd, F_GETFL) | O_NONBLOCK);
}

static void plant_request(void)
{
    char line[16384];
    int n = snprintf(line, sizeof line, "SENSE %llu %llx", (unsigned long long)sim_ms(),
                     (unsigned long long)h_driven_mask());
    for (int i = 0; i < nch; i++)
        n += snprintf(line + n, sizeof line - (size_t)n, " %ld", lround(ch[i].pos));
    snprintf(line + n, sizeof line - (size_t)n, "\n");
    plant_send(line);
    plant_waiting = 1;
}

static int parse_list(const char *v, int32_t *out, int max)
{
    int k = 0;
    while (*v && *v != ' ' && k < max) {
        if (*v == '-' && !(v[1] >= '0' && v[1] <= '9')) { /* "-": no sensor */
            out[k++] = (int32_t)0xFFFFFFFF;
            v++;
        } else {
            char *end;
            out[k++] = (int32_t)strtol(v, &end, 10);
            if (end == v)
                break;
            v = end;
        }
        if (*v == ',')
            v++;
    }
    return k;
}

static void plant_reply(const char *r)
{
    if (strncmp(r, "OK", 2) != 0) {
        fprintf(stderr, "tenslab-avr-harness: plant: %s\n", r);
        return;
    }
    struct sense s;
    memset(&s, 0, sizeof s);
    const char *v;
    if (field(r, "len", &v))
        parse_list(v, s.len, nch);
    if (field(r, "cur", &v))
        parse_list(v, s.cur, nch);
    if (field(r, "jam", &v)) {
        unsigned long long m = strtoull(v, NULL, 16);
        for (int i = 0; i < nch; i++)
            ch[i].jam = (int)((m >> i) & 1);
    }
    if (field(r, "imu", &v))
        s.have_imu = parse_list(v, s.imu, 7) == 7;
    if (field(r, "gnd", &v)) {
        s.have_gnd = 1;
        s.gnd = (uint32_t)strtoul(v, NULL, 16);
        if (field(r, "gndh", &v)) {
            char *end;
            s.gndn = (uint32_t)strtoul(v, &end, 10);
            if (*end == ':') {
                end++;
                while (*end && *end != ' ' && *end != '-' && s.gndk < 8) {
                    s.gndh[s.gndk++] = (uint32_t)strtoul(end, &end, 16);
                    if (*end == ',')
                        end++;
                    else
                        break;
                }
            }
        }
    }
    send_sense(&s);
}

static void poll_plant(void)
{
    if (plant_fd < 0)
        return;
    ssize_t r = read(plant_fd, plant_in + plant_in_len, sizeof plant_in - 1 - plant_in_len);
    if (r == 0)
        die("plant link: the plant closed the connection");
    if (r > 0)
        plant_in_len += (size_t)r;
    char *nl;
    while ((nl = memchr(plant_in, '\n', plant_in_len))) {
        *nl = 0;
        plant_reply(plant_in);
        size_t used = (size_t)(nl - plant_in) + 1;
        memmove(plant_in, nl + 1, plant_in_len - used);
        plant_in_len -= used;
        plant_waiting = 0;
    }
}

/* ---- the carrier board: motors, shift registers, potentiometers ---------------------------- */
uint64_t h_driven_mask(void)
{
    uint64_t m = 0;
    for (int i = 0; i < nch; i++)
        if (ch[i].en)
            m |= 1ULL << i;
    return m;
}

static void spi_out(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    memmove(sr_shift + 1, sr_shift, sizeof sr_shift - 1); /* the chain shifts one byte on */
    sr_shift[0] = (uint8_t)value;
    /* a real 74HC595 answers nothing; give the SPI its byte back so SPIF is raised */
    avr_raise_irq(spi_in, 0);
}

static void latch_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)param;
    if (value && !irq->value)
        memcpy(sr_latched, sr_shift, sizeof sr_latched);
}

/* The chain: the first byte sent ends farthest along. The AVR sends COAST 23..16, 15..8, 7..0,
 * then DIR 23..16, 15..8, 7..0, so after six bytes sr_latched[0..2] = DIR 0-7, 8-15, 16-23 and
 * sr_latched[3..5] = COAST 0-7, 8-15, 16-23. */
static int sr_bit(int group, int i) /* group 0 = DIR, 1 = COAST */
{
    int byte = (group == 0 ? 0 : 3) + i / 8;
    return (sr_latched[byte] >> (i % 8)) & 1;
}

static void adc_trigger(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)value; (void)param;
    avr_ioport_state_t st;
    if (avr_ioctl(avr, AVR_IOCTL_IOPORT_GETSTATE(PIN_MUX_PORT), &st) != 0)
        return;
    int sel = st.port & 7;
    for (int k = 0; k < 3; k++) {
        int i = 8 * k + sel;
        uint32_t mv = 0;
        if (i < nch && ch[i].def.kind == FW_LIN) {
            double lo = ch[i].def.min - POT_MARGIN_UM, hi = ch[i].def.max + POT_MARGIN_UM;
            double f = (ch[i].pos - lo) / (hi - lo);
            f = f < 0 ? 0 : f > 1 ? 1 : f;
            mv = (uint32_t)lround(f * 5000.0);
        }
        avr_raise_irq(adc_in[k], mv);
    }
}

static void read_pins(void)
{
    for (int k = 0; k < 3; k++) {
        avr_ioport_state_t st;
        uint8_t port = 0;
        if (avr_ioctl(avr, AVR_IOCTL_IOPORT_GETSTATE(PIN_EN_PORTS[k]), &st) == 0)
            port = (uint8_t)(st.port & st.ddr);
        for (int b = 0; b < 8; b++) {
            int i = 8 * k + b;
            if (i >= nch)
                break;
            ch[i].en = (port >> b) & 1;
            ch[i].dir = sr_bit(0, i);
            ch[i].coast = sr_bit(1, i);
        }
    }
}

#define LAG_S 0.030
static void motors_step(double dt)
{
    read_pins();
    for (int i = 0; i < nch; i++) {
        struct chan *c = &ch[i];
        double lo = c->def.kind == FW_LIN ? c->def.min - POT_MARGIN_UM : c->def.min;
        double hi = c->def.kind == FW_LIN ? c->def.max + POT_MARGIN_UM : c->def.max;
        double cmd = 0;
        if (c->en)
            cmd = c->dir ? c->def.speed : -c->def.speed;
        else if (c->coast && c->def.kind == FW_SPOOL)
            cmd = c->def.speed; /* unpowered spool: the string pays out */
        if (c->jam)
            cmd = 0, c->vel = 0;
        c->vel += (cmd - c->vel) * (dt / LAG_S);
        c->pos += c->vel * dt;
        if (c->pos < lo) c->pos = lo, c->vel = 0;
        if (c->pos > hi) c->pos = hi, c->vel = 0;
    }
}

static avr_cycle_count_t probe_last, probe_max, probe_n;
static avr_cycle_count_t probe_rise, probe_high, probe_high_max, probe_highs;
static void probe_pin(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq; (void)param;
    if (probe_last && avr->cycle - probe_last > probe_max)
        probe_max = avr->cycle - probe_last;
    probe_last = avr->cycle;
    probe_n++;
    if (value) {
        probe_rise = avr->cycle;
    } else if (probe_rise) { /* a high pulse: how long the probed code ran */
        avr_cycle_count_t d = avr->cycle - probe_rise;
        probe_high += d;
        probe_highs++;
        if (d > probe_high_max)
            probe_high_max = d;
    }
}

static int has_spool;
#define SENSE_MS 20
static avr_cycle_count_t tick_1ms(struct avr_t *a, avr_cycle_count_t when, void *param)
{
    (void)param;
    motors_step(0.001);
    uint64_t t = sim_ms();
    if (has_spool && t % 2 == 0)
        send_enc();
    /* every 20 ms (the plant link's slowest): at 10 ms the sensor board's frames (~180 bytes at
     * 1 Mbaud, an RX interrupt a byte, a CRC a frame) took a fifth of the AVR's idle cycles */
    if (t - last_sense_ms >= SENSE_MS || last_sense_ms == 0) {
        if (plant_fd < 0) {
            standin_sense();
            last_sense_ms = t ? t : 1;
        } else if (!plant_waiting) {
            plant_request();
            last_sense_ms = t ? t : 1;
        }
    }
    return when + a->frequency / 1000;
}

/* ---- EEPROM -------------------------------------------------------------------------------- */
static void ee_load(void)
{
    uint8_t buf[EE_SIZE];
    memset(buf, 0xFF, sizeof buf);
    FILE *f = state_path ? fopen(state_path, "rb") : NULL;
    if (f) {
        size_t n = fread(buf, 1, sizeof buf, f);
        (void)n;
        fclose(f);
    }
    avr_eeprom_desc_t d = {.ee = buf, .offset = 0, .size = EE_SIZE};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_SET, &d);
    memcpy(ee_saved, buf, sizeof buf);
}

static void ee_save(int force)
{
    if (!state_path)
        return;
    avr_eeprom_desc_t d = {.ee = NULL, .offset = 0, .size = EE_SIZE};
    avr_ioctl(avr, AVR_IOCTL_EEPROM_GET, &d); /* simavr 1.6 answers -1 even when it did it: look at d.ee */
    if (!d.ee)
        return;
    if (!force && memcmp(d.ee, ee_saved, EE_SIZE) == 0)
        return;
    char tmp[4096];
    snprintf(tmp, sizeof tmp, "%s.tmp", state_path);
    FILE *f = fopen(tmp, "wb");
    if (!f) {
        fprintf(stderr, "tenslab-avr-harness: --state %s: %s\n", state_path, strerror(errno));
        return;
    }
    fwrite(d.ee, 1, EE_SIZE, f);
    fflush(f);
    fsync(fileno(f));
    fclose(f);
    if (rename(tmp, state_path) == 0)
        memcpy(ee_saved, d.ee, EE_SIZE);
}

/* ---- main ------------------------------------------------------------------------------------ */
static void on_signal(int sig) { (void)sig; stopping = 1; }

/* ---- pacing: how well simulated time kept to the wall clock ---------------------------------
 * On a busy machine the harness can be descheduled: simulated time then falls behind and
 * catches up running unpaced, so wire and watchdog times seen from the host stretch and
 * squeeze. What it measured goes to stderr (tests judge timing results by it): at exit for
 * the whole run, on SIGUSR1 for the window since the last SIGUSR1, and a warning as soon as
 * it is more than LAG_WARN_S behind (at most every 10 s). */
#define LAG_LATE_S 0.005
#define LAG_WARN_S 0.050
#define LAG_CATCHUP_S 0.020
static volatile sig_atomic_t pacing_wanted;
static void on_usr1(int sig) { (void)sig; pacing_wanted = 1; }

struct pacing {
    double wall0, sim0; /* where the window began */
    double worst;       /* the largest lag seen, s */
    double late;        /* wall time spent more than LAG_LATE_S behind, s */
};

static void pacing_report(const char *what, const struct pacing *p, double wall, double sim)
{
    double w = wall - p->wall0, t = sim - p->sim0;
    fprintf(stderr, "pacing %s: simulated %.3f s in %.3f s of wall time (simulated/wall %.4f); "
            "more than %.0f ms behind for %.3f s, at worst %.1f ms behind\n",
            what, t, w, w > 0 ? t / w : 1.0, LAG_LATE_S * 1000, p->late, p->worst * 1000);
    fflush(stderr);
}

static void open_pty(void)
{
    char name[256];
    if (openpty(&pty_master, &pty_slave, name, NULL, NULL) < 0)
        die("openpty: %s", strerror(errno));
    struct termios t;
    tcgetattr(pty_slave, &t);
    cfmakeraw(&t);
    cfsetispeed(&t, B115200);
    cfsetospeed(&t, B115200);
    tcsetattr(pty_slave, TCSANOW, &t);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    printf("port: %s\n", name);
    fflush(stdout);
}

/* the AVR asleep (its main loop has nothing to do): simavr skips to the next event; the
 * pacing loop does the waiting. Counted: the share of cycles asleep is the AVR's idle time. */
static avr_cycle_count_t asleep_cycles;
static void no_sleep(avr_t *a, avr_cycle_count_t howLong) { (void)a; asleep_cycles += howLong; }

int main(int argc, char **argv)
{
    const char *elf = NULL, *plant = NULL, *robot = FW_ROBOT;
    int fast = 0, probe = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--plant") && i + 1 < argc)
            plant = argv[++i];
        else if (!strcmp(argv[i], "--state") && i + 1 < argc)
            state_path = argv[++i];
        else if (!strcmp(argv[i], "--robot") && i + 1 < argc)
            robot = argv[++i];
        else if (!strcmp(argv[i], "--probe"))
            probe = 1;
        else if (!strcmp(argv[i], "--fast"))
            fast = 1;
        else if (argv[i][0] != '-' && !elf)
            elf = argv[i];
        else
            die("usage: %s [--plant PATH] [--state PATH] [--robot NAME] [--fast] ELF (got %s)", argv[0], argv[i]);
    }
    if (!elf)
        die("usage: %s [--plant PATH] [--state PATH] [--robot NAME] [--fast] ELF", argv[0]);

    nch = FW_NCH;
    for (int i = 0; i < nch; i++) {
        ch[i].def = h_channels[i];
        ch[i].pos = h_channels[i].start;
        if (ch[i].def.kind == FW_SPOOL)
            has_spool = 1;
    }

    elf_firmware_t fw;
    memset(&fw, 0, sizeof fw);
    /* simavr prints "Loaded ..." on stdout: keep it off, the port line comes first */
    fflush(stdout);
    int saved_out = dup(1), devnull = open("/dev/null", O_WRONLY);
    dup2(devnull, 1);
    int bad_elf = elf_read_firmware(elf, &fw) != 0;
    fflush(stdout);
    dup2(saved_out, 1);
    close(saved_out);
    close(devnull);
    if (bad_elf)
        die("%s: not an ELF image simavr can read", elf);
    avr = avr_make_mcu_by_name("atmega2560");
    if (!avr)
        die("simavr has no atmega2560");
    avr_init(avr);
    avr->log = LOG_ERROR;
    avr_load_firmware(avr, &fw);
    avr->frequency = BOARD_F_CPU;
    avr->avcc = avr->aref = avr->vcc = 5000;
    avr->sleep = no_sleep;

    if (plant)
        plant_connect(plant, robot);
    ee_load();

    uart0 = find_uart('0');
    uart1 = find_uart('1');
    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('1'), &flags);
    flags &= ~(AVR_UART_FLAG_POLL_SLEEP | AVR_UART_FLAG_STDIO);
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('1'), &flags);
    in0 = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    in1 = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('1'), UART_IRQ_INPUT);
    spi_in = avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_INPUT);
    for (int k = 0; k < 3; k++)
        adc_in[k] = avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_ADC0 + k);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT), uart_out0, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_SPI_GETIRQ(0), SPI_IRQ_OUTPUT), spi_out, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ(PIN_LATCH_PORT), PIN_LATCH_BIT), latch_pin, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_ADC_GETIRQ, ADC_IRQ_OUT_TRIGGER), adc_trigger, NULL);
    avr_cycle_timer_register(avr, avr->frequency / 1000, tick_1ms, NULL);
    if (probe)
        avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_IOPORT_GETIRQ('B'), 6), probe_pin, NULL);

    signal(SIGINT, on_signal); /* (before the port line: a signal may follow it at once) */
    signal(SIGTERM, on_signal);
    signal(SIGHUP, on_signal);
    signal(SIGUSR1, on_usr1);
    signal(SIGPIPE, SIG_IGN);
    open_pty();

    double t0 = now_s(); /* the wall time simulated time 0 stands for (moved on where a lag is dropped) */
    const double start = t0;
    double dropped = 0;
    const avr_cycle_count_t c0 = avr->cycle;
    double last_save = t0;
    avr_cycle_count_t next_feed = 0;
    const avr_cycle_count_t chunk = avr->frequency / 5000; /* 200 us of AVR time per step */
    struct pacing total = {0, 0, 0, 0}, window = total;
    double last_wall = t0, last_warn = t0 - 10;
    while (!stopping) {
        poll_pty();
        poll_plant();
        feed_uarts();
        avr_cycle_count_t target = avr->cycle + chunk;
        while (avr->cycle < target) {
            int state = avr_run(avr);
            if (state == cpu_Done || state == cpu_Crashed)
                die("the AVR stopped (state %d) at pc 0x%x", state, avr->pc);
            if (avr->cycle >= next_feed) { /* top the FIFOs up every 32 us of AVR time */
                feed_uarts();
                next_feed = avr->cycle + 512;
            }
        }
        double now = now_s();
        double sim = (double)(avr->cycle - c0) / avr->frequency;
        if (!fast) {
            double ahead = sim - (now - t0);
            if (ahead > 0.0002) {
                struct timespec ts = {0, (long)(ahead * 1e9)};
                nanosleep(&ts, NULL);
            }
            double behind = -ahead;
            struct pacing *ps[2] = {&total, &window};
            for (int k = 0; k < 2; k++) {
                if (behind > ps[k]->worst)
                    ps[k]->worst = behind;
                if (behind > LAG_LATE_S)
                    ps[k]->late += now - last_wall;
            }
            if (behind > LAG_WARN_S && now - last_warn >= 10) {
                fprintf(stderr, "tenslab-avr-harness: %.0f ms behind real time (the machine is busy): "
                        "simulated time dropped back, wire and watchdog times seen from the host stretch\n",
                        behind * 1000);
                fflush(stderr);
                last_warn = now;
            }
            /* Catching a long lag up would run the AVR unpaced: a second of its time in a fraction
             * of the host's, so a host's heartbeats would look a second apart and trip its
             * watchdog. A lag beyond LAG_CATCHUP_S is dropped instead: the simulated clock
             * falls behind the wall, which stretches what the host sees but never squeezes it. */
            if (behind > LAG_CATCHUP_S) {
                t0 += behind - LAG_CATCHUP_S;
                dropped += behind - LAG_CATCHUP_S;
            }
        }
        last_wall = now;
        if (pacing_wanted) {
            pacing_wanted = 0;
            pacing_report("window", &window, now - start, sim);
            window = (struct pacing){now - start, sim, 0, 0};
        }
        if (now - last_save > 0.2) {
            ee_save(0);
            last_save = now;
        }
    }
    ee_save(0);
    pacing_report("run", &total, now_s() - start, (double)(avr->cycle - c0) / avr->frequency);
    if (dropped > 0)
        fprintf(stderr, "pacing: %.3f s of lag dropped (not caught up)\n", dropped);
    fprintf(stderr, "AVR asleep %.1f %% of its cycles\n", 100.0 * asleep_cycles / (double)(avr->cycle - c0 + 1));
    if (probe)
        fprintf(stderr, "probe: %llu main-loop passes, longest %.3f ms\n", (unsigned long long)probe_n,
                probe_max * 1000.0 / avr->frequency);
    if (probe && probe_highs)
        fprintf(stderr, "probe: %llu high pulses, mean %.3f ms, longest %.3f ms\n", (unsigned long long)probe_highs,
                probe_high * 1000.0 / avr->frequency / probe_highs, probe_high_max * 1000.0 / avr->frequency);
    if (plant_fd >= 0) {
        fcntl(plant_fd, F_SETFL, fcntl(plant_fd, F_GETFL) & ~O_NONBLOCK);
        plant_send("BYE\n");
    }
    return 0;
}
