# Thruster-board firmware (docs/firmware.md). Called by the top-level `make firmware`;
# O is the output folder (build/firmware there).
#
#   make -C firmware            ELF + BIN for the STM32F103RC and the QEMU build, with sizes
#   make -C firmware host       host builds for the tests: libfwcore.so and fw_fuzz
O ?= ../build/firmware
CROSS ?= arm-none-eabi-
CC_ARM := $(CROSS)gcc
OBJCOPY := $(CROSS)objcopy
SIZE := $(CROSS)size
HOSTCC ?= cc

CORE := core/proto.c core/thruster.c
PORT := port/startup.c port/port.c port/main.c
HDRS := $(wildcard core/*.h port/*.h)
WARN := -Wall -Wextra -Werror -Wshadow -Wconversion -Wno-sign-conversion
ARM_CFLAGS := -mcpu=cortex-m3 -mthumb -std=c99 -Os -g -ffunction-sections -fdata-sections -ffreestanding $(WARN)
ARM_LDFLAGS := -mcpu=cortex-m3 -mthumb -nostartfiles --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections -Lld
HOST_CFLAGS := -std=c99 -O2 -g $(WARN) -Wpedantic
# The fuzz binary runs under AddressSanitizer and UBSan where the host compiler has them.
SANITIZE ?= $(shell echo 'int main(void){return 0;}' | $(HOSTCC) -x c - -fsanitize=address,undefined -o /dev/null 2>/dev/null && echo -fsanitize=address,undefined -fno-sanitize-recover=all)

.PHONY: all host clean
all: $(O)/f103rc/usv_thruster.bin $(O)/qemu/usv_thruster.elf
	@$(SIZE) $(O)/f103rc/usv_thruster.elf $(O)/qemu/usv_thruster.elf
	@$(SIZE) $(O)/f103rc/usv_thruster.elf | awk 'NR == 2 { printf "STM32F103RC: flash %d of 262144 bytes, RAM %d of 49152 bytes (data + bss, 2048 of it the stack)\n", $$1 + $$2, $$2 + $$3 }'
	@echo "firmware: $(O)/f103rc/usv_thruster.bin (flash it: docs/firmware.md), QEMU build $(O)/qemu/usv_thruster.elf"

$(O)/f103rc/usv_thruster.elf: $(CORE) $(PORT) $(HDRS) ld/stm32f103rc.ld ld/stm32f1.ld.inc Makefile
	@mkdir -p $(@D)
	$(CC_ARM) $(ARM_CFLAGS) -DBOARD_F103RC $(CORE) $(PORT) $(ARM_LDFLAGS) -Tstm32f103rc.ld -Wl,-Map=$(@D)/usv_thruster.map -o $@

$(O)/qemu/usv_thruster.elf: $(CORE) $(PORT) $(HDRS) ld/stm32f100rb_qemu.ld ld/stm32f1.ld.inc Makefile
	@mkdir -p $(@D)
	$(CC_ARM) $(ARM_CFLAGS) -DBOARD_QEMU_F100 $(CORE) $(PORT) $(ARM_LDFLAGS) -Tstm32f100rb_qemu.ld -Wl,-Map=$(@D)/usv_thruster.map -o $@

%.bin: %.elf
	$(OBJCOPY) -O binary $< $@

host: $(O)/host/libfwcore.so $(O)/host/fw_fuzz

$(O)/host/libfwcore.so: $(CORE) host/fwhost.c $(HDRS) Makefile
	@mkdir -p $(@D)
	$(HOSTCC) $(HOST_CFLAGS) -fPIC -shared $(CORE) host/fwhost.c -o $@

$(O)/host/fw_fuzz: $(CORE) host/fw_fuzz.c $(HDRS) Makefile
	@mkdir -p $(@D)
	$(HOSTCC) $(HOST_CFLAGS) $(SANITIZE) $(CORE) host/fw_fuzz.c -o $@

clean:
	rm -rf $(O)
