/* test_core.c: unit tests of the firmware core (frame decoder, CRC, every verb, the reply
 * cache, the conditional CLEAR, latches, watchdog, stall, telemetry) and a soak of the
 * parser: SOAK_FRAMES random and damaged frames, no crash (ASan/UBSan in `make test`), every
 * frame out well formed (hal_test.c), every channel target always within its limits.
 *
 *   test_core [soak-frames]      (default 100000)
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "frame.h"
#include "fw.h"
#include "hal_test.h"

static int failures, checks;
#define CHECK(cond)                                                                  \
    do {                                                                             \
        checks++;                                                                    \
        if (!(cond)) {                                                               \
            failures++;                                                              \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                            \
    } while (0)
#define CHECK_HAS(text, part)                                                                    \
    do {                                                                                         \
        checks++;                                                                                \
        if (!strstr((text), (part))) {                                                           \
            failures++;                                                                          \
            fprintf(stderr, "%s:%d: %s lacks \"%s\": %s\n", __FILE__, __LINE__, #text, part, text); \
        }                                                                                        \
    } while (0)

/* ---- helpers ----------------------------------------------------------------------------------- */
static char line_buf[1024];

static int frame_of(char *dst, size_t cap, unsigned id, const char *body)
{
    char b[600];
    int n = snprintf(b, sizeof b, "%u %s", id, body);
    return snprintf(dst, cap, "$%s*%04X\n", b, crc16_ccitt((const uint8_t *)b, (uint16_t)n));
}

static void raw(const char *bytes)
{
    test_out_clear();
    fw_rx((const uint8_t *)bytes, (uint16_t)strlen(bytes));
}

/* the reply to `id`: the text between "$<id> " and "*" ("" if none) */
static const char *find_reply(unsigned id)
{
    char head[16];
    const char *p, *star;
    snprintf(head, sizeof head, "$%u ", id);
    line_buf[0] = '\0';
    for (p = test_out; (p = strstr(p, head)) != NULL; p++) {
        if (p != test_out && p[-1] != '\n') continue;
        star = strchr(p, '*');
        if (!star) break;
        p += strlen(head);
        snprintf(line_buf, sizeof line_buf, "%.*s", (int)(star - p), p);
        break;
    }
    return line_buf;
}

static const char *req(unsigned id, const char *body)
{
    char f[700];
    frame_of(f, sizeof f, id, body);
    raw(f);
    return find_reply(id);
}

static unsigned count_of(const char *text, const char *part)
{
    unsigned n = 0;
    const char *p = text;
    while ((p = strstr(p, part)) != NULL) { n++; p += strlen(part); }
    return n;
}

static void boot(int wipe)
{
    if (wipe) test_wipe_persist();
    test_hal_reset();
    fw_init();
}

static void run(uint32_t ms) /* time passes with a live host: a PING every 400 ms */
{
    while (ms) {
        uint32_t k = ms > 400 ? 400 : ms;
        test_step(k);
        ms -= k;
        req(65000, "PING");
    }
}

static void ready(void) /* booted and RESET acknowledged */
{
    boot(1);
    req(1, "CLEAR");
}

/* ---- CRC and the decoder ------------------------------------------------------------------------- */
static enum frame_event feed(struct frame_dec *d, const char *s, struct frame *f, const char **reason)
{
    enum frame_event last = FRAME_NONE, ev;
    *reason = "";
    for (; *s; s++) {
        ev = frame_push(d, (uint8_t)*s, f);
        if (ev != FRAME_NONE) last = ev;
        if (ev == FRAME_BAD) *reason = f->reason;
    }
    return last;
}

static void test_crc_and_decoder(void)
{
    struct frame_dec d;
    struct frame f;
    const char *why;
    char big[700], fr[700];

    CHECK(crc16_ccitt((const uint8_t *)"123456789", 9) == 0x29B1);
    CHECK(crc16_ccitt((const uint8_t *)"1 HELLO", 7) == 0x7DF0);
    frame_init(&d);
    CHECK(feed(&d, "$1 HELLO*7DF0\n", &f, &why) == FRAME_OK && f.id == 1 && !strcmp(f.verb, "HELLO") && f.checked);
    CHECK(feed(&d, "$1 HELLO*7df0\r\n", &f, &why) == FRAME_OK); /* either case; CR LF */
    CHECK(feed(&d, "$16 SETALL 250000 300000 300000 220000*FB18\n", &f, &why) == FRAME_OK && f.argc == 4 &&
          !strcmp(f.argv[3], "220000"));
    CHECK(feed(&d, "$1 HELLO*7DF1\n", &f, &why) == FRAME_BAD && !strcmp(why, "crc"));
    CHECK(feed(&d, "$1 HELLO*7DF\n", &f, &why) == FRAME_BAD && !strcmp(why, "checksum-format"));
    CHECK(feed(&d, "$1 HELLO*7DFG\n", &f, &why) == FRAME_BAD && !strcmp(why, "checksum-format"));
    CHECK(feed(&d, "$1 PING*925DX", &f, &why) == FRAME_BAD && !strcmp(why, "checksum-format")); /* LF lost */
    CHECK(feed(&d, "\n", &f, &why) == FRAME_NONE);
    CHECK(feed(&d, "$1 HEL\tLO*7DF0\n", &f, &why) == FRAME_BAD && !strcmp(why, "charset"));
    CHECK(feed(&d, "$1 H\xc3\xa9LLO*7DF0\n", &f, &why) == FRAME_BAD && !strcmp(why, "charset"));
    frame_of(fr, sizeof fr, 1, " PING");
    CHECK(feed(&d, fr, &f, &why) == FRAME_BAD && !strcmp(why, "syntax")); /* double space */
    frame_of(fr, sizeof fr, 1, "PING ");
    CHECK(feed(&d, fr, &f, &why) == FRAME_BAD && !strcmp(why, "syntax")); /* trailing space */
    CHECK(feed(&d, "$01 PING*0000\n", &f, &why) == FRAME_BAD && !strcmp(why, "crc"));
    {
        char b[32];
        int n = snprintf(b, sizeof b, "$01 PING*%04X\n", crc16_ccitt((const uint8_t *)"01 PING", 7));
        (void)n;
        CHECK(feed(&d, b, &f, &why) == FRAME_BAD && !strcmp(why, "syntax")); /* leading zero */
        snprintf(b, sizeof b, "$65536 PING*%04X\n", crc16_ccitt((const uint8_t *)"65536 PING", 10));
        CHECK(feed(&d, b, &f, &why) == FRAME_BAD && !strcmp(why, "syntax"));
        snprintf(b, sizeof b, "$1 ping*%04X\n", crc16_ccitt((const uint8_t *)"1 ping", 6));
        CHECK(feed(&d, b, &f, &why) == FRAME_BAD && !strcmp(why, "syntax")); /* checked verbs are upper case */
        snprintf(b, sizeof b, "$1 ABCDEFGHI*%04X\n", crc16_ccitt((const uint8_t *)"1 ABCDEFGHI", 11));
        CHECK(feed(&d, b, &f, &why) == FRAME_BAD && !strcmp(why, "syntax")); /* verb of 9 */
        snprintf(b, sizeof b, "$65535 ABCDEFGH*%04X\n", crc16_ccitt((const uint8_t *)"65535 ABCDEFGH", 14));
        CHECK(feed(&d, b, &f, &why) == FRAME_OK && f.id == 65535);
    }
    CHECK(feed(&d, "$1 PI$1 HELLO*7DF0\n", &f, &why) == FRAME_OK); /* the last event */
    frame_init(&d);
    CHECK(frame_push(&d, '$', &f) == FRAME_NONE && frame_push(&d, '1', &f) == FRAME_NONE &&
          frame_push(&d, '$', &f) == FRAME_BAD && !strcmp(f.reason, "interrupted"));
    frame_init(&d);
    CHECK(feed(&d, "junk\n", &f, &why) == FRAME_BAD && !strcmp(why, "garbage"));
    CHECK(feed(&d, "\r\n\n", &f, &why) == FRAME_NONE); /* blank lines are not garbage */
    CHECK(feed(&d, "xx$1 HELLO*7DF0\n", &f, &why) == FRAME_OK); /* garbage reported at the '$' */
    CHECK(feed(&d, "$1 ESTOP\n", &f, &why) == FRAME_OK && !f.checked && !strcmp(f.verb, "ESTOP"));
    CHECK(feed(&d, "$7   estop   now \n", &f, &why) == FRAME_OK && !f.checked && !strcmp(f.verb, "ESTOP") &&
          f.argc == 1 && f.id == 7);
    CHECK(feed(&d, "$1 PING\n", &f, &why) == FRAME_OK && !f.checked); /* refused by the core */
    /* a line of 511 bytes + LF is the longest; 512 without an end of line is too long */
    memset(big, 'A', sizeof big);
    {
        int body = 505; /* "$" + body + "*XXXX\n" = 512 */
        char b[600];
        int n;
        memcpy(b, "1 X ", 4);
        memset(b + 4, 'A', (size_t)body - 4);
        b[body] = '\0';
        n = snprintf(fr, sizeof fr, "$%s*%04X\n", b, crc16_ccitt((const uint8_t *)b, (uint16_t)body));
        CHECK(n == 512);
        CHECK(feed(&d, fr, &f, &why) == FRAME_OK && f.argc == 1);
        b[body] = 'A';
        b[body + 1] = '\0';
        n = snprintf(fr, sizeof fr, "$%s*%04X\n", b, crc16_ccitt((const uint8_t *)b, (uint16_t)(body + 1)));
        CHECK(n == 513);
        CHECK(feed(&d, fr, &f, &why) == FRAME_BAD && !strcmp(why, "too-long"));
        CHECK(feed(&d, "$1 HELLO*7DF0\n", &f, &why) == FRAME_OK); /* and then it resynchronises */
    }
    big[0] = '$';
    big[650] = '\0';
    CHECK(feed(&d, big, &f, &why) == FRAME_BAD && !strcmp(why, "too-long"));
    CHECK(feed(&d, "AAAA\n", &f, &why) == FRAME_BAD && !strcmp(why, "garbage")); /* the rest of that line */
    CHECK(feed(&d, "$1 HELLO*7DF0\n", &f, &why) == FRAME_OK);
}

/* ---- verbs ---------------------------------------------------------------------------------------- */
static void test_verbs(void)
{
    const char *r;
    char body[600];
    boot(1);
    CHECK_HAS(test_out, "$0 EV BOOT boot=1 fw=");
    r = req(1, "HELLO");
    CHECK_HAS(r, "OK proto=1 rev=2 robot=test-rig ch=4 fw=");
    CHECK_HAS(r, " sn=TEST-0001 boot=1 wd=1000 wdmode=hold maxlen=512 imu=1");
    CHECK_HAS(req(2, "HELLO x"), "ER 2 SYNTAX expected-0-arguments got-1");
    CHECK(!strcmp(req(3, "CHAN 0"), "OK ch=0 kind=lin unit=um min=200000 max=300000 speed=20000 len=1 edge=1-5"));
    CHECK(!strcmp(req(3, "CHAN 2"),
                  "OK ch=2 kind=spool unit=cnt min=0 max=5215 speed=1304 len=1 cpr=4096 rad=10000 zero=80000 edge=1-3"));
    CHECK(!strcmp(req(3, "CHAN 3"),
                  "OK ch=3 kind=spool unit=cnt min=0 max=5215 speed=1304 len=1 cpr=4096 rad=10000 zero=80000"));
    CHECK(!strcmp(req(4, "CHAN 4"), "ER 5 CHANNEL ch=4 channels=0..3"));
    CHECK(!strcmp(req(4, "CHAN -1"), "ER 5 CHANNEL ch=-1 channels=0..3"));
    CHECK(!strcmp(req(4, "CHAN x"), "ER 2 SYNTAX not-an-integer:x"));
    CHECK(!strcmp(req(4, "CHAN 1234567890"), "ER 2 SYNTAX not-an-integer:1234567890"));
    CHECK_HAS(req(5, "STAT"), "st=RESET latch=RESET mv=0 flt=0 boot=1 bad=0 estops=0 gnd=482 gndh=3:142,502,482");
    CHECK(!strcmp(req(6, "SET 0 250000"), "ER 9 RESET CLEAR-first"));
    CHECK(!strcmp(req(7, "CLEAR"), "OK"));
    CHECK(!strcmp(req(8, "SET 0 350000"), "ER 4 RANGE ch=0 value=350000 min=200000 max=300000"));
    CHECK(!strcmp(req(8, "SET 9 250000"), "ER 5 CHANNEL ch=9 channels=0..3"));
    CHECK(!strcmp(req(8, "SET 0"), "ER 2 SYNTAX expected-2-arguments got-1"));
    CHECK(!strcmp(req(8, "SET 0 2.5"), "ER 2 SYNTAX not-an-integer:2.5"));
    CHECK(!strcmp(req(9, "SET 0 260000"), "OK"));
    CHECK_HAS(req(10, "STAT"), "st=MOVING latch=- mv=1 ");
    run(700); /* 10 mm at 20 mm/s: 0.5 s and the approach */
    CHECK(test_motor(0) >= 260000 - 50 && test_motor(0) <= 260000 + 50);
    CHECK_HAS(req(11, "STAT"), "st=READY latch=- mv=0 ");
    /* the speed limit: 20 mm in 0.5 s is at most 10 mm */
    CHECK(!strcmp(req(12, "SET 0 240000"), "OK"));
    run(500);
    CHECK(test_motor(0) >= 250000 - 1 && test_motor(0) < 252000);
    run(1000);
    r = req(13, "POS");
    snprintf(body, sizeof body, " %d 300000 2608 0", test_motor(0));
    CHECK_HAS(r, body);
    CHECK(test_motor(0) >= 240000 - 50 && test_motor(0) <= 240000 + 50);
    CHECK(!strcmp(req(14, "SETALL 250000 300000 100"), "ER 2 SYNTAX expected-4-arguments got-3"));
    CHECK(!strcmp(req(14, "SETALL 250000 300000 100 6000"), "ER 4 RANGE ch=3 value=6000 min=0 max=5215"));
    CHECK(!strcmp(req(14, "SETALL 250000 30000x 100 6000"), "ER 2 SYNTAX not-an-integer:30000x"));
    CHECK(fw_target(0) == 240000 && fw_target(2) == 2608); /* all or nothing */
    CHECK(!strcmp(req(15, "SETALL 250000 290000 2000 100"), "OK"));
    CHECK(fw_target(1) == 290000 && fw_target(3) == 100);
    run(100);
    CHECK(!strcmp(req(16, "HOLD"), "OK"));
    CHECK(fw_target(0) == test_motor(0) && fw_target(0) > 240000 && fw_target(0) < 250000);
    run(300);
    CHECK_HAS(req(17, "STAT"), "st=READY");
    r = req(18, "LEN");
    CHECK_HAS(r, " - "); /* channel 1 has no sensor */
    CHECK(!strncmp(r, "OK t=", 5));
    CHECK_HAS(req(19, "CUR"), " 20 20 20 20");
    CHECK_HAS(req(20, "IMU"), " -362214 881143 -117673 -280250 -5681 -5615 -5695");
    CHECK(!strcmp(req(21, "PING"), "OK"));
    CHECK(!strcmp(req(21, "PING now"), "ER 2 SYNTAX expected-0-arguments got-1"));
    CHECK(!strcmp(req(22, "FLY"), "ER 3 UNKNOWN FLY"));
    {
        char f[64];
        frame_of(f, sizeof f, 0, "PING");
        raw(f);
        CHECK_HAS(test_out, "$0 ER 2 SYNTAX id-0-is-the-firmware's*");
    }
    CHECK(!strcmp(req(23, "TELEM 10"), "ER 4 RANGE value=10 min=20 max=60000"));
    CHECK(!strcmp(req(23, "TELEM 60001"), "ER 4 RANGE value=60001 min=20 max=60000"));
    CHECK(!strcmp(req(23, "TELEM -5"), "ER 4 RANGE value=-5 min=20 max=60000"));
    CHECK(!strcmp(req(24, "TELEM 100"), "OK"));
    test_out_clear();
    test_step(350);
    CHECK(count_of(test_out, "$0 TEL t=") == 3);
    CHECK_HAS(test_out, " st=READY mv=0 ");
    CHECK(!strcmp(req(25, "TELEM 0"), "OK"));
    test_out_clear();
    test_step(300);
    CHECK(count_of(test_out, "TEL") == 0);
    CHECK(!strcmp(req(26, "ESTOP"), "OK"));
    CHECK(!strcmp(req(27, "SET 0 250000"), "ER 6 ESTOP CLEAR-first"));
    CHECK(!strcmp(req(27, "SETALL 1 2 3 4"), "ER 6 ESTOP CLEAR-first")); /* whatever the values */
    CHECK(!strcmp(req(28, "ESTOP now please"), "OK ignored=2"));
    CHECK_HAS(req(29, "STAT"), "st=ESTOP latch=ESTOP mv=0 flt=0 boot=1 bad=0 estops=2");
    raw("$30 ESTOP\n");
    CHECK(!strcmp(find_reply(30), "OK"));
    raw("$31 estop  now\r\n");
    CHECK(!strcmp(find_reply(31), "OK ignored=1"));
    raw("$32 PING\n");
    CHECK_HAS(test_out, "$0 ER 1 BADFRAME no-checksum*");
    CHECK_HAS(req(33, "STAT"), "estops=4 gnd=");
    CHECK_HAS(req(33, "STAT"), " bad=1 ");
    CHECK(!strcmp(req(34, "CLEAR"), "OK"));
    CHECK(!strcmp(req(35, "BYE"), "OK"));
    CHECK(!strcmp(req(35, "BYE x"), "ER 2 SYNTAX expected-0-arguments got-1"));
}

/* ---- latches, persistence, watchdog, stall -------------------------------------------------------- */
static void test_latches(void)
{
    const char *r;
    ready();
    CHECK(!strcmp(req(2, "ESTOP"), "OK"));
    boot(0); /* a reset: the ESTOP latch and the count survive, boot counts on */
    CHECK_HAS(test_out, "$0 EV BOOT boot=2 ");
    CHECK_HAS(req(3, "STAT"), "st=ESTOP latch=ESTOP,RESET mv=0 flt=0 boot=2 bad=0 estops=1");
    CHECK(!strcmp(req(4, "CLEAR"), "OK"));
    boot(0);
    CHECK_HAS(req(5, "STAT"), "latch=RESET mv=0 flt=0 boot=3 bad=0 estops=1");
    CHECK(!strcmp(req(6, "ESTOP"), "OK"));
    {
        uint32_t saves = test_persist_saves;
        CHECK(!strcmp(req(6, "ESTOP"), "OK")); /* the cached repeat: nothing new to store */
        CHECK(test_persist_saves == saves);
    }
    test_corrupt_persist(); /* a damaged record may have held a stop: ESTOP latched, counts afresh */
    boot(0);
    CHECK_HAS(req(7, "STAT"), "latch=ESTOP,RESET mv=0 flt=0 boot=1 bad=0 estops=0");

    /* telemetry that falls behind sends one frame, not a backlog */
    ready();
    CHECK(!strcmp(req(8, "TELEM 20"), "OK"));
    test_out_clear();
    test_set_ms(hal_ms() + 500);
    fw_tick();
    CHECK(count_of(test_out, "$0 TEL ") == 1);
    test_out_clear();
    test_step(20);
    CHECK(count_of(test_out, "$0 TEL ") == 1);
    req(9, "TELEM 0");

    /* the watchdog: armed by the first valid frame, hold, EV WDOG, disarmed by BYE */
    ready();
    test_out_clear();
    test_step(999);
    CHECK(count_of(test_out, "EV WDOG") == 0);
    test_step(1);
    CHECK_HAS(test_out, "$0 EV WDOG t=1000 quiet=1000 action=hold*");
    CHECK(!strcmp(req(6, "SET 0 260000"), "ER 7 WDOG CLEAR-first"));
    CHECK(!strcmp(req(7, "CLEAR"), "OK"));
    CHECK(!strcmp(req(8, "BYE"), "OK"));
    test_out_clear();
    test_step(3000);
    CHECK(count_of(test_out, "EV WDOG") == 0);
    CHECK_HAS(req(9, "STAT"), "latch=- ");
    test_out_clear();
    test_step(1000);
    CHECK(count_of(test_out, "EV WDOG") == 1); /* STAT re-armed it */
    boot(1);
    test_out_clear();
    test_step(5000);
    CHECK(count_of(test_out, "EV WDOG") == 0); /* not armed before the first valid frame */

    /* a stall: a driven channel without progress for 200 ms latches FAULT */
    ready();
    test_jam = 1;
    CHECK(!strcmp(req(10, "SET 0 280000"), "OK"));
    test_out_clear();
    test_step(199);
    CHECK(count_of(test_out, "STALL") == 0);
    test_step(30);
    CHECK_HAS(test_out, " ch=0 flt=1*");
    CHECK_HAS(test_out, "$0 EV STALL t=");
    r = req(11, "STAT");
    CHECK_HAS(r, "st=FAULT latch=FAULT mv=0 flt=1 ");
    CHECK(!strcmp(req(12, "SET 1 250000"), "ER 8 FAULT CLEAR-first"));
    CHECK(fw_target(0) == 250000); /* held where it stands */
    test_jam = 0;
    CHECK(!strcmp(req(13, "CLEAR FAULT 0"), "OK latch=-"));
    CHECK_HAS(req(14, "STAT"), "latch=- mv=0 flt=0 ");

    /* BADFRAME reports: 50 a second, then suppressed=<n> */
    ready();
    {
        int i;
        test_out_clear();
        for (i = 0; i < 200; i++) fw_rx((const uint8_t *)"$1 PING*0000\n", 13);
        CHECK(count_of(test_out, "BADFRAME crc") == 50);
        test_step(100); /* 5 tokens */
        test_out_clear();
        fw_rx((const uint8_t *)"$1 PING*0000\n", 13);
        CHECK_HAS(test_out, "$0 ER 1 BADFRAME crc suppressed=150*");
        CHECK_HAS(req(15, "STAT"), " bad=201 ");
    }
}

/* ---- revision 2: conditional CLEAR and the reply cache ---------------------------------------------- */
static void test_rev2(void)
{
    char body[600];
    ready();
    CHECK(!strcmp(req(2, "CLEAR ESTOP 0"), "OK latch=-"));
    CHECK(!strcmp(req(3, "ESTOP"), "OK"));
    CHECK(!strcmp(req(4, "CLEAR ESTOP 0"), "ER 12 STALE estops=1 latch=ESTOP"));
    CHECK(!strcmp(req(5, "CLEAR ESTOP,FOO 1"), "ER 2 SYNTAX not-latches:ESTOP,FOO allowed:ESTOP,WDOG,FAULT,RESET"));
    CHECK(!strcmp(req(5, "CLEAR ESTOP, 1"), "ER 2 SYNTAX not-latches:ESTOP, allowed:ESTOP,WDOG,FAULT,RESET"));
    CHECK(!strcmp(req(5, "CLEAR - 1"), "ER 2 SYNTAX not-latches:- allowed:ESTOP,WDOG,FAULT,RESET"));
    CHECK(!strcmp(req(6, "CLEAR ESTOP -1"), "ER 2 SYNTAX not-a-count:-1 allowed:0..4294967295"));
    CHECK(!strcmp(req(6, "CLEAR ESTOP 4294967296"), "ER 2 SYNTAX not-a-count:4294967296 allowed:0..4294967295"));
    {
        char longname[400];
        memset(longname, 'A', 256);
        strcpy(longname + 256, "ESTOP 1");
        snprintf(body, sizeof body, "CLEAR %s", longname);
        CHECK(!strncmp(req(6, body), "ER 2 SYNTAX not-latches:AAAA", 28)); /* no wrap-around of a name */
        CHECK(fw_latches() == 1);
    }
    CHECK(!strcmp(req(6, "CLEAR ESTOP 1 2"), "ER 2 SYNTAX expected-0-or-2-arguments got-3"));
    CHECK(!strcmp(req(6, "CLEAR ESTOP"), "ER 2 SYNTAX expected-0-or-2-arguments got-1"));
    CHECK(fw_latches() == 1);
    /* partial: WDOG named, ESTOP stays */
    test_step(1000); /* WDOG trips */
    CHECK_HAS(req(7, "STAT"), "latch=ESTOP,WDOG ");
    CHECK(!strcmp(req(8, "CLEAR WDOG 1"), "OK latch=ESTOP"));
    CHECK(!strcmp(req(9, "CLEAR ESTOP,WDOG,FAULT,RESET 1"), "OK latch=-"));
    CHECK(!strcmp(req(9, "CLEAR ESTOP,WDOG,FAULT,RESET 1"), "OK latch=-")); /* cached: same reply */

    /* the cache: a retried ESTOP is counted once and still stops */
    ready();
    CHECK(!strcmp(req(50, "ESTOP"), "OK"));
    CHECK(!strcmp(req(50, "ESTOP"), "OK"));
    CHECK(fw_estops() == 1);
    CHECK(!strcmp(req(51, "CLEAR ESTOP 1"), "OK latch=-"));
    CHECK(!strcmp(req(52, "SET 0 280000"), "OK"));
    test_step(100);
    CHECK(!strcmp(req(50, "ESTOP"), "OK")); /* CLEAR emptied the cache: a new stop */
    CHECK(fw_estops() == 2);
    CHECK(fw_target(0) == test_motor(0) && fw_target(0) < 280000);
    /* the repeated ESTOP after motion was set again still stops (and is not counted) */
    CHECK(!strcmp(req(53, "CLEAR ESTOP 2"), "OK latch=-"));
    CHECK(!strcmp(req(54, "ESTOP"), "OK"));
    CHECK(!strcmp(req(55, "CLEAR ESTOP 3"), "OK latch=-"));
    CHECK(!strcmp(req(56, "SET 0 290000"), "OK"));
    CHECK(!strcmp(req(57, "ESTOP"), "OK"));
    CHECK(fw_estops() == 4);
    CHECK(!strcmp(req(57, "ESTOP"), "OK")); /* cached */
    CHECK(fw_estops() == 4 && (fw_latches() & 1));
    /* typed ESTOPs never hit the cache: each counted */
    raw("$58 ESTOP\n");
    raw("$58 ESTOP\n");
    CHECK(fw_estops() == 6);
    /* a retried SET is answered from the cache, not carried out again */
    CHECK(!strcmp(req(59, "CLEAR"), "OK"));
    CHECK(!strcmp(req(60, "SET 0 280000"), "OK"));
    CHECK(!strcmp(req(61, "HOLD"), "OK"));
    CHECK(!strcmp(req(60, "SET 0 280000"), "OK"));
    CHECK(fw_target(0) == test_motor(0) && fw_target(0) != 280000);
    /* reads are simply answered again */
    CHECK(!strncmp(req(62, "POS"), "OK t=", 5) && !strncmp(req(62, "POS"), "OK t=", 5));
    /* 4 entries: the fifth newer one evicts the oldest */
    CHECK(!strcmp(req(70, "SET 1 250000"), "OK"));
    req(71, "TELEM 0");
    req(72, "TELEM 0");
    req(73, "TELEM 0");
    req(74, "HOLD");
    CHECK(fw_target(1) != 250000);
    CHECK(!strcmp(req(70, "SET 1 250000"), "OK"));
    CHECK(fw_target(1) == 250000); /* carried out again */
    /* the key is (id, body CRC): the same id with another body is a new command */
    CHECK(!strcmp(req(70, "SET 1 260000"), "OK"));
    CHECK(fw_target(1) == 260000);
    /* a refusal is cached too, until CLEAR */
    CHECK(!strcmp(req(80, "ESTOP"), "OK"));
    CHECK(!strcmp(req(81, "SET 1 270000"), "ER 6 ESTOP CLEAR-first"));
    CHECK(!strcmp(req(82, "CLEAR"), "OK"));
    CHECK(!strcmp(req(81, "SET 1 270000"), "OK"));
    /* HELLO starts a session: no reply of the last one is reused */
    CHECK(!strcmp(req(90, "SET 1 280000"), "OK"));
    req(91, "HOLD");
    req(92, "HELLO");
    CHECK(!strcmp(req(90, "SET 1 280000"), "OK"));
    CHECK(fw_target(1) == 280000);
}

/* ---- the soak ------------------------------------------------------------------------------------------ */
static uint32_t rng_state = 0x12345678u;
static uint32_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 17;
    rng_state ^= rng_state << 5;
    return rng_state;
}

static const char *const verbs[] = {"HELLO", "CHAN", "SET", "SETALL", "HOLD", "POS", "LEN", "CUR", "IMU",
                                    "STAT", "PING", "ESTOP", "CLEAR", "TELEM", "BYE", "FLY", "set"};

static int rand_value(char *dst, size_t cap)
{
    switch (rnd() % 10) {
    case 0: return snprintf(dst, cap, "%d", (int)(rnd() % 2000000000u) - 1000000000);
    case 1: return snprintf(dst, cap, "-%u", rnd() % 1000u);
    case 2: return snprintf(dst, cap, "%u", 199990 + rnd() % 20);
    case 3: return snprintf(dst, cap, "%u", 299990 + rnd() % 20);
    case 4: return snprintf(dst, cap, "%u", 5210 + rnd() % 10);
    case 5: return snprintf(dst, cap, "%u", rnd() % 6);
    case 6: return snprintf(dst, cap, "ESTOP,WDOG");
    case 7: return snprintf(dst, cap, "99999999999");
    case 8: return snprintf(dst, cap, "%u", rnd());
    default: return snprintf(dst, cap, "%u", 200000 + rnd() % 100001);
    }
}

/* mostly within channel ch's limits, sometimes just outside or wild */
static int rand_near(char *dst, size_t cap, unsigned ch)
{
    struct fw_chan_cfg c;
    unsigned r = rnd() % 100;
    fw_channel((uint8_t)ch, &c);
    if (r < 85) return snprintf(dst, cap, "%ld", (long)(c.min + (int32_t)(rnd() % (uint32_t)(c.max - c.min + 1))));
    if (r < 90) return snprintf(dst, cap, "%ld", (long)(c.min - 1 - (int32_t)(rnd() % 3)));
    if (r < 95) return snprintf(dst, cap, "%ld", (long)(c.max + 1 + (int32_t)(rnd() % 3)));
    return rand_value(dst, cap);
}

static void check_targets(void)
{
    uint8_t i;
    struct fw_chan_cfg c;
    for (i = 0; i < FW_NCH; i++) {
        fw_channel(i, &c);
        if (fw_target(i) < c.min || fw_target(i) > c.max) {
            fprintf(stderr, "soak: channel %u target %ld outside [%ld, %ld]\n", i, (long)fw_target(i), (long)c.min,
                    (long)c.max);
            abort();
        }
    }
}

static unsigned long moved; /* soak frames after which a target had changed */

static unsigned long soak(unsigned long frames)
{
    unsigned long k, acted = 0;
    moved = 0;
    char body[700], f[800];
    boot(1);
    for (k = 0; k < frames; k++) {
        int n = 0, args, i, len;
        unsigned kind = rnd() % 8;
        unsigned pick = rnd() % 100;
        const char *verb = pick < 35 ? "SET" : pick < 60 ? "SETALL" : verbs[rnd() % (sizeof verbs / sizeof verbs[0])];
        args = (rnd() % 4 == 0) ? FW_NCH : (int)(rnd() % 4);
        if (rnd() % 5) args = !strcmp(verb, "SET") ? 2 : !strcmp(verb, "SETALL") ? FW_NCH : args;
        n = snprintf(body, sizeof body, "%u %s", rnd() % 3 ? 1 + rnd() % 65535 : rnd() % 70000, verb);
        for (i = 0; i < args && n < 500; i++) {
            body[n++] = ' ';
            if (!strcmp(verb, "SET") && args == 2) /* a channel (or not), then a value near its limits */
                n += i == 0 ? snprintf(body + n, sizeof body - (size_t)n, "%d", (int)(rnd() % 7) - 1)
                            : rand_near(body + n, sizeof body - (size_t)n, (unsigned)(rnd() % FW_NCH));
            else if (!strcmp(verb, "SETALL"))
                n += rand_near(body + n, sizeof body - (size_t)n, (unsigned)i % FW_NCH);
            else
                n += rand_value(body + n, sizeof body - (size_t)n);
        }
        len = snprintf(f, sizeof f, "$%s*%04X\n", body, crc16_ccitt((const uint8_t *)body, (uint16_t)n));
        if (len > (int)sizeof f - 1) len = (int)sizeof f - 1;
        switch (kind) {
        case 0: /* random bytes */
            for (i = 0; i < len; i++) f[i] = (char)(rnd() & 0xFF);
            break;
        case 1: /* one byte damaged */
            f[rnd() % (unsigned)len] = (char)(rnd() & 0xFF);
            break;
        case 2: /* cut short (the next frame interrupts it) */
            len = 1 + (int)(rnd() % (unsigned)len);
            break;
        case 3: /* its end of line lost */
            len--;
            break;
        case 4: /* without checksum */
            len = n + 1;
            f[len++] = '\n';
            break;
        default: /* intact */
            acted++;
            break;
        }
        {
            int32_t before[FW_NCH];
            uint8_t j;
            for (j = 0; j < FW_NCH; j++) before[j] = fw_target(j);
            fw_rx((const uint8_t *)f, (uint16_t)len);
            for (j = 0; j < FW_NCH; j++)
                if (fw_target(j) != before[j]) { moved++; break; }
        }
        check_targets();
        if (rnd() % 4 == 0) test_step(rnd() % 5);
        if (rnd() % 8 == 0) { /* keep motion possible: a person clears now and then */
            char c[64];
            frame_of(c, sizeof c, 1 + rnd() % 1000, "CLEAR");
            fw_rx((const uint8_t *)c, (uint16_t)strlen(c));
        }
        if (rnd() % 20000 == 0) boot(0);
        check_targets();
    }
    test_step(2000);
    check_targets();
    return acted;
}

int main(int argc, char **argv)
{
    unsigned long frames = argc > 1 ? strtoul(argv[1], NULL, 10) : 100000ul, intact;
    uint32_t out_before;
    test_crc_and_decoder();
    test_verbs();
    test_latches();
    test_rev2();
    out_before = test_frames_out;
    intact = soak(frames);
    printf("test_core: %d checks, %d failed; soak: %lu frames (%lu intact), %lu frames out, %lu changed a target, targets always "
           "within limits\n",
           checks, failures, frames, intact, (unsigned long)(test_frames_out - out_before), moved);
    return failures ? 1 : 0;
}
