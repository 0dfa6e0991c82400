# Flight software: native build (unit tests, host executable) and the PowerPC cross build.
#   make -C fsw            # both, then the native unit tests
#   make -C fsw native     # build/native/test_fsw, build/native/blacklion-fsw,
#                          # build/native/libblacklion-fsw.so (the FSW in a caller's process)
#   make -C fsw ppc        # build/ppc/blacklion-fsw: static 32-bit big-endian PowerPC ELF
#   make -C fsw cross      # ppc and build/{arm,aarch64,riscv64,sparc64}/blacklion-fsw: static
#                          # ELFs for 32-bit little-endian ARM (armhf), aarch64, riscv64 and
#                          # 64-bit SPARC (qemu-arm, qemu-aarch64, qemu-riscv64, qemu-sparc64
#                          # run them; same register file, same bits)
#   make -C fsw arm-baremetal  # build/arm-baremetal/blacklion-fsw: bare-metal ELF for QEMU's ARM
#                          # `virt` machine (bsp/virt/), and build/qemu/libblgate.so, the board's
#                          # TCG plugin gate (qemu/gate.c; docs/full-system.md)
#   make -C fsw mps2-baremetal  # build/mps2-baremetal/blacklion-fsw: bare-metal ELF for QEMU's
#                          # Cortex-M3 `mps2-an385` machine (bsp/mps2/, soft float), and the gate
#   make -C fsw riscv-baremetal  # build/riscv-baremetal/blacklion-fsw: bare-metal ELF for QEMU's
#                          # RISC-V `virt` machine, 32-bit (qemu-system-riscv32; bsp/riscv-virt/,
#                          # RV32IMAFDC hard float, picolibc), and the gate
#   make -C fsw riscv64-baremetal  # build/riscv64-baremetal/blacklion-fsw: the same for its
#                          # 64-bit machine (qemu-system-riscv64; RV64IMAFDC), and the gate
#   make -C fsw check      # run the native unit tests
# The C header build/gen/datasheet_gen.h is generated from datasheet.toml (never committed).
PYTHON    ?= python3
CC        ?= gcc
PPC_CC    ?= powerpc-linux-gnu-gcc
ARM_CC    ?= arm-linux-gnueabihf-gcc
AARCH64_CC ?= aarch64-linux-gnu-gcc
RISCV64_CC ?= riscv64-linux-gnu-gcc
SPARC64_CC ?= sparc64-linux-gnu-gcc
BAREMETAL_CC ?= arm-none-eabi-gcc
RISCV_BAREMETAL_CC ?= riscv64-unknown-elf-gcc
B         := build
GEN       := $(B)/gen/datasheet_gen.h
CSTD      := -std=c99 -Wall -Wextra -Werror -Wno-missing-field-initializers -O2
INC       := -Iinclude -Isrc -I$(B)/gen
CORE      := src/adcs_math.c src/ccsds.c src/adcs.c src/exec.c bsp/bsp_regs.c
HDRS      := $(wildcard include/*.h src/*.h bsp/*.h) $(GEN)
TARGET    := $(CORE) bsp/bsp_target.c src/main.c

.PHONY: all native ppc arm aarch64 riscv64 sparc64 cross arm-baremetal mps2-baremetal riscv-baremetal riscv64-baremetal check clean
all: native cross arm-baremetal mps2-baremetal riscv-baremetal riscv64-baremetal check

$(GEN): datasheet.toml tools/gen_header.py ../src/blacklion/fsw/datasheet.py
	$(PYTHON) tools/gen_header.py --out $@
	@touch $@

native: $(B)/native/test_fsw $(B)/native/blacklion-fsw $(B)/native/libblacklion-fsw.so
ppc: $(B)/ppc/blacklion-fsw
arm: $(B)/arm/blacklion-fsw
aarch64: $(B)/aarch64/blacklion-fsw
riscv64: $(B)/riscv64/blacklion-fsw
sparc64: $(B)/sparc64/blacklion-fsw
cross: ppc arm aarch64 riscv64 sparc64

$(B)/native/test_fsw: $(CORE) bsp/bsp_mem.c tests/test_fsw.c $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) -g $(INC) -Ibsp -o $@ $(CORE) bsp/bsp_mem.c tests/test_fsw.c -lm

$(B)/native/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -o $@ $(TARGET) -lm

$(B)/native/libblacklion-fsw.so: $(CORE) bsp/bsp_mem.c bsp/bsp_lib.c $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) -fPIC -shared $(INC) -Ibsp -o $@ $(CORE) bsp/bsp_mem.c bsp/bsp_lib.c -lm

$(B)/ppc/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(PPC_CC) $(CSTD) -mcpu=750 -static $(INC) -o $@ $(TARGET) -lm

# -ffp-contract=off: no fused multiply-add (aarch64 and riscv64 have one), so every target
# rounds as the PowerPC build does (-std=c99 implies it already; said here for the record)
$(B)/arm/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(ARM_CC) $(CSTD) -ffp-contract=off -static $(INC) -o $@ $(TARGET) -lm

$(B)/aarch64/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(AARCH64_CC) $(CSTD) -ffp-contract=off -static $(INC) -o $@ $(TARGET) -lm

$(B)/riscv64/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(RISCV64_CC) $(CSTD) -ffp-contract=off -static $(INC) -o $@ $(TARGET) -lm

# 64-bit SPARC (big-endian, as LEON boards are; qemu-sparc64)
$(B)/sparc64/blacklion-fsw: $(TARGET) $(HDRS)
	@mkdir -p $(@D)
	$(SPARC64_CC) $(CSTD) -ffp-contract=off -static $(INC) -o $@ $(TARGET) -lm

# The bare-metal BSPs: bsp/bsp_gate.c (the register file, the gate, the clock, main; shared)
# over the machine's bsp_<machine>.c and its bsp_machine.h (-Ibsp/<machine>); the ARM
# machines' exit is bsp/arm_semihost.c (semihosting)
GATE_BSP := bsp/bsp_gate.c

# bare metal on QEMU's ARM virt (Cortex-A15): Thumb-2, VFPv3-D16 hard float (the multilib
# Debian's newlib has), no unaligned accesses (the MMU is off: all memory is Device memory)
VIRT_FLAGS := -mthumb -march=armv7-a+fp -mfloat-abi=hard -mno-unaligned-access
arm-baremetal: $(B)/arm-baremetal/blacklion-fsw $(B)/qemu/libblgate.so
VIRT_BSP := $(GATE_BSP) bsp/arm_semihost.c bsp/virt/bsp_virt.c
$(B)/arm-baremetal/blacklion-fsw: $(CORE) $(VIRT_BSP) bsp/virt/bsp_machine.h bsp/virt/start.S bsp/virt/virt.ld $(HDRS)
	@mkdir -p $(@D)
	$(BAREMETAL_CC) $(CSTD) -ffp-contract=off $(VIRT_FLAGS) $(INC) -Ibsp -Ibsp/virt -nostartfiles \
	  -T bsp/virt/virt.ld -o $@ bsp/virt/start.S $(CORE) $(VIRT_BSP) -lm -lc -lgcc

# bare metal on QEMU's mps2-an385 (Cortex-M3): Thumb-2, no FPU (soft float: libgcc's double
# arithmetic and newlib's libm, correctly rounded as the hardware's is)
MPS2_FLAGS := -mthumb -mcpu=cortex-m3 -mfloat-abi=soft
mps2-baremetal: $(B)/mps2-baremetal/blacklion-fsw $(B)/qemu/libblgate.so
MPS2_BSP := $(GATE_BSP) bsp/arm_semihost.c bsp/mps2/bsp_mps2.c
$(B)/mps2-baremetal/blacklion-fsw: $(CORE) $(MPS2_BSP) bsp/mps2/bsp_machine.h bsp/mps2/start.S bsp/mps2/mps2.ld $(HDRS)
	@mkdir -p $(@D)
	$(BAREMETAL_CC) $(CSTD) -ffp-contract=off $(MPS2_FLAGS) $(INC) -Ibsp -Ibsp/mps2 -nostartfiles \
	  -T bsp/mps2/mps2.ld -o $@ bsp/mps2/start.S $(CORE) $(MPS2_BSP) -lm -lc -lgcc

# bare metal on QEMU's RISC-V virt, 32-bit (qemu-system-riscv32): RV32IMAFDC, hard double
# (ilp32d), machine mode; picolibc's libc and libm (the multilib rv32imafdc/ilp32d), its
# crt0 not used (bsp/riscv-virt/start.S)
RISCV_VIRT_FLAGS := -march=rv32imafdc -mabi=ilp32d -mcmodel=medany --specs=picolibc.specs
RISCV_BSP := $(GATE_BSP) bsp/riscv-virt/bsp_riscv_virt.c
riscv-baremetal: $(B)/riscv-baremetal/blacklion-fsw $(B)/qemu/libblgate.so
$(B)/riscv-baremetal/blacklion-fsw: $(CORE) $(RISCV_BSP) bsp/riscv-virt/bsp_machine.h bsp/riscv-virt/start.S bsp/riscv-virt/riscv-virt.ld $(HDRS)
	@mkdir -p $(@D)
	$(RISCV_BAREMETAL_CC) $(CSTD) -ffp-contract=off $(RISCV_VIRT_FLAGS) $(INC) -Ibsp -Ibsp/riscv-virt \
	  -nostartfiles -T bsp/riscv-virt/riscv-virt.ld -o $@ bsp/riscv-virt/start.S $(CORE) \
	  $(RISCV_BSP) -lm -lc -lgcc

# ... and on its 64-bit machine (qemu-system-riscv64): RV64IMAFDC, lp64d (picolibc's default
# multilib), the same BSP
RISCV64_VIRT_FLAGS := -march=rv64imafdc -mabi=lp64d -mcmodel=medany --specs=picolibc.specs
riscv64-baremetal: $(B)/riscv64-baremetal/blacklion-fsw $(B)/qemu/libblgate.so
$(B)/riscv64-baremetal/blacklion-fsw: $(CORE) $(RISCV_BSP) bsp/riscv-virt/bsp_machine.h bsp/riscv-virt/start.S bsp/riscv-virt/riscv-virt.ld $(HDRS)
	@mkdir -p $(@D)
	$(RISCV_BAREMETAL_CC) $(CSTD) -ffp-contract=off $(RISCV64_VIRT_FLAGS) $(INC) -Ibsp -Ibsp/riscv-virt \
	  -nostartfiles -T bsp/riscv-virt/riscv-virt.ld -o $@ bsp/riscv-virt/start.S $(CORE) \
	  $(RISCV_BSP) -lm -lc -lgcc

# the gate: a TCG plugin for qemu-system-* (built for this host; its ABI in qemu/plugin_abi.h)
$(B)/qemu/libblgate.so: qemu/gate.c qemu/plugin_abi.h
	@mkdir -p $(@D)
	$(CC) -std=c99 -Wall -Wextra -Werror -O2 -fPIC -shared -o $@ qemu/gate.c

check: $(B)/native/test_fsw
	$(B)/native/test_fsw

clean:
	rm -rf $(B)
