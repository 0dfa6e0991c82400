# The example's flight software for its little-endian ARM board (and natively, to compare).
#   make -C examples/rate_damping        # build/fsw-arm (static, qemu-arm runs it), build/fsw-native,
#                                        # build/mdb.xml (the ground's XTCE, from datasheet.toml)
PYTHON ?= python3
ARM_CC ?= arm-linux-gnueabihf-gcc
CC ?= gcc
CFLAGS := -std=c99 -D_DEFAULT_SOURCE -Wall -Wextra -Werror -O2
all: build/fsw-arm build/fsw-native build/mdb.xml
build/mdb.xml: datasheet.toml
	@mkdir -p build
	$(PYTHON) -m blacklion datasheet xtce datasheet.toml --out $@
build/fsw-arm: fsw.c
	@mkdir -p build
	$(ARM_CC) $(CFLAGS) -static -o $@ fsw.c
build/fsw-native: fsw.c
	@mkdir -p build
	$(CC) $(CFLAGS) -o $@ fsw.c
clean:
	rm -rf build
