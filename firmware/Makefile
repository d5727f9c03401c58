# tenslab reference firmware (docs: README.md).
#
#   make native ROBOT_HEADER=path/robot.h BUILD=dir   the Linux target: $(BUILD)/tenslab-fw
#   make native-asan ...                              the same under ASan+UBSan: $(BUILD)/tenslab-fw-asan
#   make test                                         unit tests + parser soak under ASan+UBSan
#   make decoder                                      $(BUILD)/decode_stdin: the frame decoder over stdin
#   make size ...                                     text/data/bss of the native build, and avr-size
#                                                     of the ATmega2560 image when avr-gcc is installed
#   make avr / simavr-harness ...                     the ATmega2560 image and its simavr harness (avr.mk)
#
# ROBOT_HEADER comes from tenslab.firmware.config (python -m tenslab.firmware.build writes one).

CC ?= gcc
BUILD ?= build
ROBOT_HEADER ?= test/robot_test.h
SOAK ?= 100000
CFLAGS_COMMON := -std=c99 -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes
CFLAGS_NATIVE := $(CFLAGS_COMMON) -O2
SANITIZE := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
CFLAGS_SAN := $(CFLAGS_COMMON) -O1 -g $(SANITIZE)

CORE := src/frame.c src/fw.c
CORE_H := src/hal.h src/fw.h src/frame.h
LINUX := src/linux/main.c src/linux/sim.c
LINUX_H := src/linux/linux.h src/linux/board.h
HEADER_DEF = -DROBOT_HEADER='"$(abspath $(ROBOT_HEADER))"'

.PHONY: native native-asan test decoder size clean

include avr.mk

native: $(BUILD)/tenslab-fw
native-asan: $(BUILD)/tenslab-fw-asan

$(BUILD)/tenslab-fw: $(CORE) $(CORE_H) $(LINUX) $(LINUX_H) $(ROBOT_HEADER) Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS_NATIVE) -Isrc -Isrc/linux $(HEADER_DEF) -o $@ $(CORE) $(LINUX) -lutil

$(BUILD)/tenslab-fw-asan: $(CORE) $(CORE_H) $(LINUX) $(LINUX_H) $(ROBOT_HEADER) Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS_SAN) -Isrc -Isrc/linux $(HEADER_DEF) -o $@ $(CORE) $(LINUX) -lutil

# the unit tests always use their own robot (test/robot_test.h) and board
$(BUILD)/test_core: $(CORE) $(CORE_H) test/test_core.c test/hal_test.c test/hal_test.h test/robot_test.h src/linux/board.h Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS_SAN) -Isrc -Isrc/linux -Itest -DROBOT_HEADER='"robot_test.h"' -o $@ $(CORE) test/hal_test.c test/test_core.c

# the decoder alone over stdin: the Python tests compare it event by event with codec.Decoder
$(BUILD)/decode_stdin: src/frame.c src/frame.h src/hal.h test/decode_stdin.c Makefile
	@mkdir -p $(BUILD)
	$(CC) $(CFLAGS_SAN) -Isrc -Isrc/linux -o $@ src/frame.c test/decode_stdin.c

decoder: $(BUILD)/decode_stdin

test: $(BUILD)/test_core $(BUILD)/decode_stdin
	ASAN_OPTIONS=abort_on_error=1:detect_leaks=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 $(BUILD)/test_core $(SOAK)

size: $(BUILD)/tenslab-fw
	size $(BUILD)/tenslab-fw
	@if command -v $(AVR_CC) >/dev/null; then $(MAKE) --no-print-directory size-avr; fi

clean:
	rm -rf $(BUILD)
