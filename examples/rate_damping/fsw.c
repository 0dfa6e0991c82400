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
#define CTRL_CYCLE 0x04
#define CTRL_FSW_CYCLES 0x08
#define CTRL_MET_SECONDS 0x0C
#define CTRL_MET_SUBSECONDS 0x10
#define TM_DN_BYTES 0xC0
#define TM_DN_QUEUE 0xC8
#define TM_DN_QUEUE_BYTES 56
#define RD_HK_APID 0x0B0
#define RD_HK_BYTES 40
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

static void be(uint8_t* p, uint32_t v, int n) { /* CCSDS packets: big-endian */
    for (int i = 0; i < n; ++i) p[i] = (uint8_t)(v >> (8 * (n - 1 - i)));
}
static void be_f32(uint8_t* p, float f) {
    uint32_t b;
    memcpy(&b, &f, 4);
    be(p, b, 4);
}

/* RD_HK (datasheet.toml): primary header, MET seconds and subseconds, cycle, omega, voltages */
static void housekeeping(uint8_t* r, uint32_t seq, const float omega[3], const float volts[3]) {
    uint32_t used = le32(r + TM_DN_BYTES);
    if (used + RD_HK_BYTES > TM_DN_QUEUE_BYTES) return; /* the board has not drained: drop */
    uint8_t* p = r + TM_DN_QUEUE + used;
    be(p, 0x0800u | RD_HK_APID, 2);          /* version 0, telemetry, secondary header */
    be(p + 2, 0xC000u | (seq & 0x3FFFu), 2); /* unsegmented, sequence count */
    be(p + 4, RD_HK_BYTES - 7, 2);
    be(p + 6, le32(r + CTRL_MET_SECONDS), 4);
    be(p + 10, le32(r + CTRL_MET_SUBSECONDS) & 0xFFFFu, 2);
    be(p + 12, le32(r + CTRL_CYCLE), 4);
    for (int i = 0; i < 3; ++i) {
        be_f32(p + 16 + 4 * i, omega[i]);
        be_f32(p + 28 + 4 * i, volts[i]);
    }
    put32(r + TM_DN_BYTES, used + RD_HK_BYTES);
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
    uint32_t seq = 0;
    while (read(bell, &c, 1) == 1) {
        const int valid = le32(r + GYRO_VALID) == 1;
        float omega[3], volts[3];
        for (int i = 0; i < 3; ++i) {
            /* the body gets the opposite of the wheel's torque: spinning a wheel up along the
             * body's rate brakes the body */
            double v = valid ? GAIN_V_PER_RAD_S * f64_at(r + GYRO_OMEGA + 8 * i) : 0.0;
            v = v > LIMIT_V ? LIMIT_V : v < -LIMIT_V ? -LIMIT_V : v;
            omega[i] = (float)f64_at(r + GYRO_OMEGA + 8 * i);
            volts[i] = (float)v;
            put_f32(r + WHEELS_VOLTAGE + 4 * i, volts[i]);
        }
        housekeeping(r, seq++, omega, volts);
        put32(r + CTRL_FSW_CYCLES, le32(r + CTRL_FSW_CYCLES) + 1);
        if (write(ack, &c, 1) != 1) return 1;
    }
    return 0;
}
