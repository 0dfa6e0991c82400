/* A flight software of one's own (examples/rate_damping): rate damping with three wheels on
 * the body axes, for a little-endian ARM board (datasheet.toml). It keeps the board protocol of
 * docs/board.md in its own code: map the register file named by --regs, wait for a byte on
 * the --doorbell descriptor, do one cycle, answer one byte on --ack. Registers are read and
 * written byte by byte in the datasheet's (little-endian) order, whatever the processor's. */
#include <fcntl.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

#define REGS_BYTES 256
#define CTRL_MAGIC 0x00
#define CTRL_FSW_CYCLES 0x08
#define GYRO_VALID 0x40
#define GYRO_OMEGA 0x48
#define WHEELS_VOLTAGE 0x80
#define MAGIC 0x4D594252u
#define GAIN_V_PER_RAD_S 200.0 /* V per rad/s: the damping gain */
#define LIMIT_V 10.0

static uint64_t le64(const uint8_t* p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
    return v;
}
static uint32_t le32(const uint8_t* p) { return (uint32_t)le64(p) & 0xFFFFFFFFu; }
static void put32(uint8_t* p, uint32_t v) {
    for (int i = 0; i < 4; ++i) p[i] = (uint8_t)(v >> (8 * i));
}
static double f64_at(const uint8_t* p) {
    uint64_t b = 0;
    double d;
    for (int i = 7; i >= 0; --i) b = (b << 8) | p[i];
    memcpy(&d, &b, 8);
    return d;
}
static void put_f32(uint8_t* p, float f) {
    uint32_t b;
    memcpy(&b, &f, 4);
    put32(p, b);
}

static const char* arg(int argc, char** argv, const char* name) {
    for (int i = 1; i + 1 < argc; ++i)
        if (strcmp(argv[i], name) == 0) return argv[i + 1];
    fprintf(stderr, "usage: fsw --regs FILE --doorbell FD --ack FD (missing %s)\n", name);
    exit(2);
}

int main(int argc, char** argv) {
    int fd = open(arg(argc, argv, "--regs"), O_RDWR);
    int bell = atoi(arg(argc, argv, "--doorbell")), ack = atoi(arg(argc, argv, "--ack"));
    uint8_t* r = fd < 0 ? MAP_FAILED : mmap(0, REGS_BYTES, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    if (r == MAP_FAILED) {
        perror("fsw: the register file");
        return 1;
    }
    if (le32(r + CTRL_MAGIC) != MAGIC) {
        fprintf(stderr, "fsw: no board magic (0x%08x): not this board's register file\n",
                le32(r + CTRL_MAGIC));
        return 1;
    }
    char c;
    while (read(bell, &c, 1) == 1) {
        const int valid = le32(r + GYRO_VALID) == 1;
        for (int i = 0; i < 3; ++i) {
            /* the body gets the opposite of the wheel's torque: spinning a wheel up along the
             * body's rate brakes the body */
            double v = valid ? GAIN_V_PER_RAD_S * f64_at(r + GYRO_OMEGA + 8 * i) : 0.0;
            v = v > LIMIT_V ? LIMIT_V : v < -LIMIT_V ? -LIMIT_V : v;
            put_f32(r + WHEELS_VOLTAGE + 4 * i, (float)v);
        }
        put32(r + CTRL_FSW_CYCLES, le32(r + CTRL_FSW_CYCLES) + 1);
        if (write(ack, &c, 1) != 1) return 1;
    }
    return 0;
}
