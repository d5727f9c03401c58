/* The unit tests' robot: two linear actuators and two spools (a real robot has one kind;
 * the core handles each channel by its own kind). */
#ifndef TENSLAB_ROBOT_TEST_H
#define TENSLAB_ROBOT_TEST_H
#define FW_ROBOT "test-rig"
#define FW_NCH 4
#define FW_SERIAL "TEST-0001"
#define FW_WD_MS 1000
#define FW_WD_RELEASE 0
#define FW_STALL_MS 200
#define FW_IMU 1
#define FW_CHANNELS \
    {.min = 200000, .max = 300000, .speed = 20000, .start = 250000, .kind = FW_LIN, .len = 1, .edge = "1-5"}, \
    {.min = 200000, .max = 300000, .speed = 20000, .start = 300000, .kind = FW_LIN, .len = 0, .edge = "2-7"}, \
    {.min = 0, .max = 5215, .speed = 1304, .start = 2608, .rad = 10000, .zero = 80000, .cpr = 4096, .kind = FW_SPOOL, .len = 1, .edge = "1-3"}, \
    {.min = 0, .max = 5215, .speed = 1304, .start = 0, .rad = 10000, .zero = 80000, .cpr = 4096, .kind = FW_SPOOL, .len = 1, .edge = ""}
#endif
