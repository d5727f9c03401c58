/* linux/main.c: the native target. The firmware core as a Linux process behind a pty.
 *
 *   tenslab-fw [--plant PATH] [--state PATH] [--jam HEX]
 *
 * First stdout line: "port: /dev/pts/N" (flushed); then the host opens that port. The
 * actuators are simulated here (sim.c); the sensors come from the plant link (SPEC: a Unix
 * socket, --plant) or, without one, from a stand-in plant that reports each actuator's own
 * length (unit tests). --state keeps the boot counter, the ESTOP latch and the estops count
 * in a file across restarts (written atomically). --jam (stand-in plant only) jams channels
 * from the start: a stall to detect. SIGTERM/SIGINT end it cleanly (exit 0).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pty.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "linux.h"

static int pty_master = -1, pty_slave = -1;
static struct timespec t_start;
static const char *state_path;
static struct fw_persist ram_state; /* without --state: kept for this process only */
static uint8_t have_ram_state;
static volatile sig_atomic_t stopping;

int linux_stopping(void) { return stopping != 0; }
static unsigned long tx_dropped;

void hal_init(void) { clock_gettime(CLOCK_MONOTONIC, &t_start); }

uint32_t hal_ms(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint32_t)((t.tv_sec - t_start.tv_sec) * 1000LL + (t.tv_nsec - t_start.tv_nsec) / 1000000LL);
}

uint16_t hal_uart_read(uint8_t *buf, uint16_t max)
{
    ssize_t n = read(pty_master, buf, max);
    return n > 0 ? (uint16_t)n : 0;
}

void hal_uart_write(const uint8_t *buf, uint16_t n)
{
    /* A pty has flow control, a UART has none. A host that reads keeps the pty's buffer far
     * from full; once it is full nobody reads: wait 20 ms for room once, then drop frames
     * (counted on stderr) without waiting until the port takes bytes again, so the control
     * loop never stalls behind an unread port (telemetry with no host attached). */
    static uint8_t congested;
    while (n) {
        ssize_t k = write(pty_master, buf, n);
        if (k > 0) {
            buf += k;
            n = (uint16_t)(n - k);
            congested = 0;
        } else if (k < 0 && errno == EINTR) {
            continue;
        } else if (k < 0 && errno == EAGAIN && !congested) {
            struct pollfd p = {pty_master, POLLOUT, 0};
            if (poll(&p, 1, 20) <= 0) congested = 1;
        } else {
            if (!tx_dropped++) fprintf(stderr, "tenslab-fw: nobody reads the port; dropping output\n");
            return;
        }
    }
}

/* ---- the state file ----------------------------------------------------------------------------- */
uint8_t hal_persist_load(struct fw_persist *p)
{
    FILE *f;
    unsigned long magic, boot, estops, estop, check;
    int ok;
    if (!state_path) {
        if (have_ram_state) *p = ram_state;
        return have_ram_state;
    }
    f = fopen(state_path, "r");
    if (!f) return 0;
    ok = fscanf(f, "tenslab-fw-state magic=%lx boot=%lu estops=%lu estop=%lu check=%lx", &magic, &boot, &estops,
                &estop, &check) == 5;
    fclose(f);
    if (!ok || boot > 0xFFFFFFFFul || estops > 0xFFFFFFFFul || estop > 1 || check > 0xFFFFul) {
        fprintf(stderr, "tenslab-fw: state file %s is damaged: ESTOP latched to be safe\n", state_path);
        memset(p, 0, sizeof *p); /* the core finds its check wrong and latches ESTOP */
        return 1;
    }
    memset(p, 0, sizeof *p);
    p->magic = (uint32_t)magic;
    p->boot = (uint32_t)boot;
    p->estops = (uint32_t)estops;
    p->estop = (uint8_t)estop;
    p->check = (uint16_t)check;
    return 1;
}

void hal_persist_save(const struct fw_persist *p)
{
    char tmp[4096];
    FILE *f;
    if (!state_path) {
        ram_state = *p;
        have_ram_state = 1;
        return;
    }
    if (snprintf(tmp, sizeof tmp, "%s.tmp", state_path) >= (int)sizeof tmp) return;
    f = fopen(tmp, "w");
    if (!f) {
        fprintf(stderr, "tenslab-fw: cannot write %s: %s\n", tmp, strerror(errno));
        return;
    }
    fprintf(f, "tenslab-fw-state magic=%lx boot=%lu estops=%lu estop=%u check=%x\n", (unsigned long)p->magic,
            (unsigned long)p->boot, (unsigned long)p->estops, (unsigned)p->estop, (unsigned)p->check);
    if (fflush(f) != 0 || fsync(fileno(f)) != 0) {
        fclose(f);
        return;
    }
    fclose(f);
    if (rename(tmp, state_path) != 0)
        fprintf(stderr, "tenslab-fw: cannot replace %s: %s\n", state_path, strerror(errno));
}

/* ---- the pty -------------------------------------------------------------------------------------- */
static void open_pty(void)
{
    struct termios tio;
    char *name;
    if (openpty(&pty_master, &pty_slave, NULL, NULL, NULL) != 0) {
        fprintf(stderr, "tenslab-fw: openpty: %s\n", strerror(errno));
        exit(1);
    }
    /* raw: no echo, no line discipline; the slave stays open here so the master never reads
     * EIO between two host sessions */
    tcgetattr(pty_slave, &tio);
    cfmakeraw(&tio);
    tcsetattr(pty_slave, TCSANOW, &tio);
    fcntl(pty_master, F_SETFL, fcntl(pty_master, F_GETFL) | O_NONBLOCK);
    fcntl(pty_master, F_SETFD, FD_CLOEXEC);
    fcntl(pty_slave, F_SETFD, FD_CLOEXEC);
    name = ttyname(pty_slave);
    if (!name) {
        fprintf(stderr, "tenslab-fw: ttyname: %s\n", strerror(errno));
        exit(1);
    }
    printf("port: %s\n", name);
    fflush(stdout);
}

static void on_signal(int sig)
{
    (void)sig;
    stopping = 1;
}

static void usage(void)
{
    fprintf(stderr, "usage: tenslab-fw [--plant PATH] [--state PATH] [--jam HEX]\n");
    exit(2);
}

int main(int argc, char **argv)
{
    const char *plant_path = NULL;
    uint64_t jam = 0;
    int i;
    struct sigaction sa;
    uint8_t buf[512]; /* one read of the pty: a frame's worth; more waits for the next loop */

    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--plant") && i + 1 < argc) plant_path = argv[++i];
        else if (!strcmp(argv[i], "--state") && i + 1 < argc) state_path = argv[++i];
        else if (!strcmp(argv[i], "--jam") && i + 1 < argc) {
            char *end;
            errno = 0;
            jam = strtoull(argv[++i], &end, 16);
            if (errno || *end || end == argv[i]) usage();
        } else usage();
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    hal_init();
    sim_init(jam);
    if (plant_path) plant_open(plant_path); /* HELLO and a first SENSE before serving */
    open_pty();
    fw_init();
    while (!stopping) {
        struct pollfd fds[2];
        int nfds = 1;
        uint16_t n;
        fds[0].fd = pty_master;
        fds[0].events = POLLIN;
        fds[0].revents = 0;
        if (plant_fd() >= 0) {
            fds[1].fd = plant_fd();
            fds[1].events = POLLIN;
            fds[1].revents = 0;
            nfds = 2;
        }
        if (poll(fds, (nfds_t)nfds, 1) < 0 && errno != EINTR) break;
        sim_step();
        if (nfds == 2 && (fds[1].revents & (POLLIN | POLLHUP | POLLERR))) plant_read();
        for (i = 0; i < 8 && (n = hal_uart_read(buf, sizeof buf)) > 0; i++) /* <= 4 KB a pass: a flood */
            fw_rx(buf, n);                                                    /* never starves the loop */
        sim_step();
        fw_tick();
        plant_maybe_sense();
    }
    plant_close();
    if (tx_dropped) fprintf(stderr, "tenslab-fw: %lu frames dropped (port not read)\n", tx_dropped);
    return 0;
}
