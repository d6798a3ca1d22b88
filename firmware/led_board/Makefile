# The LED-board firmware: `make` builds build/cortex-m3/led_board.elf for QEMU's lm3s6965evb and
# prints its size report; `make CPU=cortex-m0plus` builds the same for a Cortex-M0+.
# Options: BUILD=dir, FRAMES=0 (leave frame support out of the codec), HEARTBEAT_MS, BOARD_NAME,
# MAX_MESSAGE (receive limit, default 4096). Needs arm-none-eabi-gcc (Debian gcc-arm-none-eabi).

CPU ?= cortex-m3
BUILD ?= build/$(CPU)
FRAMES ?= 1
HEARTBEAT_MS ?= 5000
BOARD_NAME ?= ledboard
MAX_MESSAGE ?= 4096
PYTHON ?= python3
CROSS ?= arm-none-eabi-

HERE := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
PROTO := $(abspath $(HERE)../../protocol/c)

CC := $(CROSS)gcc
SIZE := $(CROSS)size
CFLAGS := -mcpu=$(CPU) -mthumb -Os -std=c99 -Wall -Wextra -Werror -pedantic -ffreestanding \
          -ffunction-sections -fdata-sections -fstack-usage -fcallgraph-info=su -g \
          -I$(HERE) -I$(PROTO) -DHEARTBEAT_MS=$(HEARTBEAT_MS)u -DBOARD_NAME='"$(BOARD_NAME)"' \
          -DBOARD_MAX_MESSAGE=$(MAX_MESSAGE)u
ifeq ($(FRAMES),0)
CFLAGS += -DFERHAL_NO_FRAMES
endif
LDFLAGS := -mcpu=$(CPU) -mthumb -nostartfiles --specs=nano.specs -T $(HERE)lm3s6965.ld -Wl,--gc-sections \
           -Wl,-Map=$(BUILD)/led_board.map
LIBS := -lc -lgcc

SRCS := $(HERE)main.c $(HERE)board.c $(HERE)uart.c $(HERE)startup.c $(PROTO)/ferhal_proto.c
OBJS := $(addprefix $(BUILD)/,$(notdir $(SRCS:.c=.o)))

all: $(BUILD)/led_board.elf $(BUILD)/led_board.bin report

$(BUILD):
	mkdir -p $@

$(BUILD)/%.o: $(HERE)%.c $(wildcard $(HERE)*.h) $(PROTO)/ferhal_proto.h | $(BUILD)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/ferhal_proto.o: $(PROTO)/ferhal_proto.c $(PROTO)/ferhal_proto.h | $(BUILD)
	$(CC) $(CFLAGS) -c $< -o $@

$(BUILD)/led_board.elf: $(OBJS) $(HERE)lm3s6965.ld
	$(CC) $(LDFLAGS) $(OBJS) $(LIBS) -o $@

$(BUILD)/led_board.bin: $(BUILD)/led_board.elf
	$(CROSS)objcopy -O binary $< $@

# bench/firmware.py: instruction counts of the codec (run in QEMU with -icount shift=0)
bench: $(BUILD)/bench.elf

$(BUILD)/bench.elf: $(BUILD)/bench.o $(BUILD)/startup.o $(BUILD)/ferhal_proto.o $(HERE)lm3s6965.ld
	$(CC) $(LDFLAGS:led_board.map=bench.map) $(BUILD)/bench.o $(BUILD)/startup.o $(BUILD)/ferhal_proto.o $(LIBS) -o $@

report: $(BUILD)/led_board.elf
	$(PYTHON) $(HERE)size_report.py --size $(SIZE) --elf $< --objects $(BUILD) | tee $(BUILD)/size_report.txt

clean:
	rm -rf $(BUILD)

.PHONY: all bench report clean
