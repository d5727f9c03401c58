/* board.h of the native (Linux) target: a hosted build, everything in RAM. */
#ifndef TENSLAB_BOARD_H
#define TENSLAB_BOARD_H
#define HAL_FW_NAME "tenslab-c/0.1.0+linux"
#endif
