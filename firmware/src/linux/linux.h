/* linux.h: the native target's own pieces (simulated actuators, plant link). */
#ifndef TENSLAB_LINUX_H
#define TENSLAB_LINUX_H

#include <stdint.h>

#include "fw.h"

void sim_init(uint64_t jam);     /* actuators at the robot's neutral; --jam for the stand-in plant */
void sim_step(void);             /* integrate the motors up to now */
void plant_open(const char *path); /* connect, HELLO, first SENSE; exits on failure */
int plant_fd(void);              /* the socket, -1 without a plant */
void plant_read(void);           /* take the plant's replies */
void plant_maybe_sense(void);    /* SENSE when due (every 10 ms, one in flight) */
void plant_close(void);          /* BYE */
int linux_stopping(void);        /* SIGTERM/SIGINT came */

#endif
