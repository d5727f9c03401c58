# The ATmega2560 target and its simavr harness (included by Makefile; docs/firmware.md, "The ATmega2560 build").
#
#   make avr ROBOT_HEADER=path/robot.h BUILD=dir   $(BUILD)/tenslab-fw.elf and .hex (avr-gcc -mmcu=atmega2560 -Os)
#   make size ...                                  avr-size of the ELF (flash = text + data, RAM = data + bss)
#   make simavr-harness ...                        $(BUILD)/tenslab-avr-harness (gcc + libsimavr), the same robot header
#
# Tools: gcc-avr, avr-libc, binutils-avr; simavr's libsimavr-dev for the harness.

AVR_CC ?= avr-gcc
AVR_OBJCOPY ?= avr-objcopy
AVR_SIZE ?= avr-size
AVR_MCU := atmega2560
AVR_CFLAGS := -mmcu=$(AVR_MCU) -DF_CPU=16000000UL -Os -std=gnu99 -Wall -Wextra -Werror -Wshadow \
	-Wstrict-prototypes -ffunction-sections -fdata-sections -Wl,--gc-sections
AVR := src/avr/hal_avr.c
AVR_H := src/avr/board.h
# pkg-config's simavr.pc names libelf as a private requirement, absent without libelf-dev: fall back
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr)

.PHONY: avr size-avr simavr-harness

avr: $(BUILD)/tenslab-fw.elf $(BUILD)/tenslab-fw.hex

$(BUILD)/tenslab-fw.elf: $(CORE) $(CORE_H) $(AVR) $(AVR_H) $(ROBOT_HEADER) avr.mk Makefile
	@mkdir -p $(BUILD)
	$(AVR_CC) $(AVR_CFLAGS) $(EXTRA_AVR_CFLAGS) -Isrc -Isrc/avr $(HEADER_DEF) -o $@ $(CORE) $(AVR)

$(BUILD)/tenslab-fw.hex: $(BUILD)/tenslab-fw.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

size-avr: $(BUILD)/tenslab-fw.elf
	$(AVR_SIZE) $(BUILD)/tenslab-fw.elf

simavr-harness: $(BUILD)/tenslab-avr-harness

$(BUILD)/tenslab-avr-harness: simavr/harness.c src/fw.h src/hal.h $(AVR_H) $(ROBOT_HEADER) avr.mk Makefile
	@mkdir -p $(BUILD)
	$(CC) -O2 -std=gnu99 -Wall -Wextra -Werror -Isrc -Isrc/avr $(HEADER_DEF) $(SIMAVR_CFLAGS) -o $@ \
		simavr/harness.c $(SIMAVR_LIBS) -lutil -lm
