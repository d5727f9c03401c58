/* fw.h: the firmware core's robot configuration, shared with targets that simulate hardware. */
#ifndef TENSLAB_FW_H
#define TENSLAB_FW_H

#include <stdint.h>

#include "hal.h"

#define FW_LIN 0   /* linear actuator: potentiometer position, um */
#define FW_SPOOL 1 /* spool motor: encoder counts */
#define FW_EDGE_LEN 16 /* an edge's name ("1-5"), NUL included; config.py checks it fits */

struct fw_chan_cfg {
    int32_t min, max; /* limits enforced, units */
    int32_t speed;    /* units per second, 1..1000000 */
    int32_t start;    /* where a simulated actuator stands at power-on (the robot's neutral) */
    uint32_t rad;     /* spool: nominal radius, um */
    uint32_t zero;    /* spool: nominal string length at count 0, um */
    uint16_t cpr;     /* spool: counts per turn */
    uint8_t kind;     /* FW_LIN or FW_SPOOL */
    uint8_t len;      /* 1: an edge-length sensor is fitted */
    char edge[FW_EDGE_LEN];
};

#ifndef ROBOT_HEADER
#define ROBOT_HEADER "robot.h"
#endif
#include ROBOT_HEADER /* FW_ROBOT FW_NCH FW_SERIAL FW_WD_MS FW_WD_RELEASE FW_STALL_MS FW_IMU FW_CHANNELS */

#if FW_NCH < 1 || FW_NCH > 48
#error "FW_NCH must be 1..48 (protocol v1 carries at most 48 channels)"
#endif
#if FW_WD_MS < 1 || FW_WD_MS > 600000
#error "FW_WD_MS must be 1..600000"
#endif
#ifndef HAL_FW_NAME
#define HAL_FW_NAME "tenslab-c/0.1.0"
#endif

/* Channel ch's configuration (from program memory on boards that keep it there); ch < FW_NCH. */
void fw_channel(uint8_t ch, struct fw_chan_cfg *out);

/* For tests and simulated targets: the core's view of channel ch (targets are always within
 * [min, max]: the soak checks it). */
int32_t fw_target(uint8_t ch);
uint8_t fw_latches(void); /* bit 0 ESTOP, 1 WDOG, 2 FAULT, 3 RESET */
uint32_t fw_estops(void);

#endif
