/* hal_test.h: the unit tests' hardware layer: a clock the test sets, captured output,
 * simulated motors (as the native target's), a jam mask, a persist record in RAM. */
#ifndef TENSLAB_HAL_TEST_H
#define TENSLAB_HAL_TEST_H
#include <stdint.h>
#include "fw.h"

#define OUT_MAX 65536
extern char test_out[OUT_MAX + 1]; /* everything the firmware sent since test_out_clear() */
extern uint32_t test_out_n;
extern uint32_t test_frames_out;
extern uint64_t test_jam;
void test_out_clear(void);
void test_hal_reset(void);  /* power off: motors at their start, clock 0 (the persist record stays) */
void test_wipe_persist(void);
void test_corrupt_persist(void); /* flip a bit of the stored record */
extern uint32_t test_persist_saves;
void test_step(uint32_t ms); /* advance the clock 1 ms at a time: motors, then fw_tick() */
void test_set_ms(uint32_t ms);
int32_t test_motor(uint8_t ch);
#endif
