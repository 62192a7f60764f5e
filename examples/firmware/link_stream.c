/*
 * Firmware example: stream the sensors' running totals as link frames (docs/link.md).
 *
 * The loop a microcontroller runs: every sample interval, read each sensor's motion (the
 * hardware-abstraction function osp_hal_read_motion), add valid readings to its running
 * totals, and send one data frame; a header at start and every HEADER_EVERY frames.  The host
 * records it with `optosphere record /dev/ttyACM0 --layout L.toml --out DIR`.
 *
 * Build and run on a PC (a simulated HAL: 8 sensors, binary frames on stdout):
 *     cc -std=c99 -O2 -I../../csrc link_stream.c ../../csrc/osp_link.c -o link_stream
 *     ./link_stream 1000 > frames.bin
 * On hardware, build with -DOSP_HAL_PMW3360 and provide the board functions declared below
 * (SPI, chip select, microsecond clock, USB CDC write).  tests/test_link_c.py decodes this
 * program's output.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "osp_link.h"

#define N_SENSORS 8
#define RATE_HZ 1000u
#define HEADER_EVERY 100u

/* The names of the layout file's [[sensor]] entries, in the order the frames carry them: the
 * host checks osp_link_layout_id() of these against the layout it is given. */
static const char *const sensor_names[N_SENSORS] = {"s1", "s2", "s3", "s4", "s5", "s6", "s7", "s8"};

/* One sensor's motion since the previous read. */
typedef struct {
    int32_t dx, dy;  /* counts */
    uint8_t squal;   /* surface quality */
    uint8_t status;  /* OSP_LINK_ST_* (VALID when dx, dy are a reading) */
} osp_hal_motion;

/* ------------------------------------------------------------------ the HAL */

#ifdef OSP_HAL_PMW3360
/*
 * PixArt PMW3360 (and PMW3389, PAW3395 with their register maps): one motion burst read.
 * The board provides these (they are not part of optosphere):
 */
extern void board_cs(int sensor, int active);    /* chip select of that sensor */
extern uint8_t board_spi_xfer(uint8_t byte);      /* one SPI byte, mode 3, <= 2 MHz */
extern void board_delay_us(uint32_t us);
extern uint32_t board_micros(void);               /* free-running us counter (wraps) */
extern void board_write(const uint8_t *p, size_t n); /* USB CDC (or UART) transmit */
extern uint32_t board_unique_id(void);            /* changes at every boot: e.g. a counter in RTC RAM */

/*
 * The SROM firmware blob.  The sensor runs only after its SROM is uploaded at power-up; PixArt
 * ships the blob with the datasheet (under its licence), so optosphere cannot: put it in
 * examples/firmware/pmw3360_srom.h as
 *     static const uint8_t pmw3360_srom[] = { 0x01, 0x04, ... };   (4094 bytes for SROM 0x04)
 * and pmw3360_init() below uploads it (datasheet: "SROM Download").
 */
#include "pmw3360_srom.h"

static void reg_write(int s, uint8_t reg, uint8_t v)
{
    board_cs(s, 1);
    board_spi_xfer((uint8_t)(reg | 0x80u));
    board_spi_xfer(v);
    board_delay_us(20); /* tSCLK-NCS(write) */
    board_cs(s, 0);
    board_delay_us(100); /* tSWW/tSWR */
}

static uint8_t reg_read(int s, uint8_t reg)
{
    uint8_t v;
    board_cs(s, 1);
    board_spi_xfer((uint8_t)(reg & 0x7Fu));
    board_delay_us(160); /* tSRAD */
    v = board_spi_xfer(0);
    board_delay_us(1);
    board_cs(s, 0);
    board_delay_us(20); /* tSRR */
    return v;
}

/* Power-up, SROM upload, and a check that it runs (SROM_ID != 0); 0 on success. */
static int pmw3360_init(int s)
{
    size_t i;
    reg_write(s, 0x3A, 0x5A); /* Power_Up_Reset */
    board_delay_us(50000);
    (void)reg_read(s, 0x02); (void)reg_read(s, 0x03); (void)reg_read(s, 0x04); (void)reg_read(s, 0x05);
    (void)reg_read(s, 0x06);
    reg_write(s, 0x10, 0x00); /* Config2: rest mode off */
    reg_write(s, 0x13, 0x1D); /* SROM_Enable: init */
    board_delay_us(10000);
    reg_write(s, 0x13, 0x18); /* SROM_Enable: start download */
    board_cs(s, 1);
    board_spi_xfer(0x62u | 0x80u); /* SROM_Load_Burst */
    board_delay_us(15);
    for (i = 0; i < sizeof pmw3360_srom; i++) {
        board_spi_xfer(pmw3360_srom[i]);
        board_delay_us(15);
    }
    board_cs(s, 0);
    board_delay_us(200);
    reg_write(s, 0x50, 0x00); /* arm the motion burst */
    return reg_read(s, 0x2A) == 0 ? -1 : 0; /* SROM_ID */
}

/* Motion burst (register 0x50): Motion, Observation, Delta_X_L/H, Delta_Y_L/H, SQUAL, ... */
static int osp_hal_read_motion(int s, osp_hal_motion *m)
{
    uint8_t b[7];
    int i;
    board_cs(s, 1);
    board_spi_xfer(0x50);
    board_delay_us(35); /* tSRAD_MOTBR */
    for (i = 0; i < 7; i++) b[i] = board_spi_xfer(0);
    board_cs(s, 0);
    m->dx = (int16_t)(uint16_t)(b[2] | (b[3] << 8));
    m->dy = (int16_t)(uint16_t)(b[4] | (b[5] << 8));
    m->squal = b[6];
    m->status = OSP_LINK_ST_SQUAL;
    if ((b[1] & 0x3Fu) == 0) m->status |= OSP_LINK_ST_NO_SENSOR; /* Observation: the SROM is not running */
    else if (b[0] & 0x08u) m->status |= OSP_LINK_ST_LIFT;         /* Lift_Stat */
    else m->status |= OSP_LINK_ST_VALID;
    return 0;
}

static int hal_init(void)
{
    int s;
    for (s = 0; s < N_SENSORS; s++)
        if (pmw3360_init(s) != 0) return -1;
    return 0;
}
static uint32_t hal_micros(void) { return board_micros(); }
static void hal_write(const uint8_t *p, size_t n) { board_write(p, n); }
static uint32_t hal_boot_id(void) { return board_unique_id(); }
static void hal_wait_next_sample(uint32_t k) { (void)k; /* a timer interrupt every 1/RATE_HZ s */ }

#else
/*
 * A simulated HAL for a PC: deterministic counts (sensor s, sample k: dx = (7k + 3s) % 11 - 5,
 * dy = (5k + s) % 7 - 3), s3 lifted for samples 100..149, time 1000 us a sample.
 */
static uint32_t sim_k = 0;

static int osp_hal_read_motion(int s, osp_hal_motion *m)
{
    m->dx = (int32_t)((7u * sim_k + 3u * (uint32_t)s) % 11u) - 5;
    m->dy = (int32_t)((5u * sim_k + (uint32_t)s) % 7u) - 3;
    m->squal = (uint8_t)(40 + s);
    m->status = OSP_LINK_ST_SQUAL | OSP_LINK_ST_VALID;
    if (s == 2 && sim_k >= 100 && sim_k < 150) m->status = OSP_LINK_ST_LIFT;
    return 0;
}
static int hal_init(void) { return 0; }
static uint32_t hal_micros(void) { return (sim_k + 1u) * (1000000u / RATE_HZ); }
static void hal_write(const uint8_t *p, size_t n) { fwrite(p, 1, n, stdout); }
static uint32_t hal_boot_id(void) { return 0x12345678u; }
static void hal_wait_next_sample(uint32_t k) { sim_k = k; }
#endif

/* ------------------------------------------------------------------ the loop */

static void send_header(uint32_t next_seq, uint32_t layout_id, uint32_t boot_id)
{
    osp_link_header h;
    uint8_t buf[64];
    size_t n;
    h.version = OSP_LINK_VERSION;
    h.n_sensors = N_SENSORS;
    h.flags = OSP_LINK_HF_SQUAL;
    h.rate_mhz = RATE_HZ * 1000u;
    h.layout_id = layout_id;
    h.boot_id = boot_id;
    h.next_seq = next_seq;
    n = osp_link_encode_header(&h, buf, sizeof buf);
    hal_write(buf, n);
}

int main(int argc, char **argv)
{
    static osp_link_data frame; /* the running totals live in it */
    uint8_t buf[OSP_LINK_MAX_FRAME];
    uint32_t k, n_frames = argc > 1 ? (uint32_t)strtoul(argv[1], NULL, 10) : 1000u;
    const uint32_t layout_id = osp_link_layout_id(sensor_names, N_SENSORS);
    const uint32_t boot_id = hal_boot_id();
    int s;
    if (hal_init() != 0) return 1;
    memset(&frame, 0, sizeof frame);
    frame.n_sensors = N_SENSORS;
    hal_write((const uint8_t *)"\0", 1); /* close whatever partial frame the host may hold */
    for (k = 0; k < n_frames; k++) {
        size_t n;
        hal_wait_next_sample(k);
        if (k % HEADER_EVERY == 0) send_header(k, layout_id, boot_id);
        for (s = 0; s < N_SENSORS; s++) {
            osp_hal_motion m;
            osp_link_sensor *t = &frame.s[s];
            if (osp_hal_read_motion(s, &m) != 0) m.status = OSP_LINK_ST_NO_SENSOR;
            /* Only valid readings enter the totals; unsigned arithmetic wraps modulo 2^32. */
            if (m.status & OSP_LINK_ST_VALID) {
                t->dx_total += (uint32_t)m.dx;
                t->dy_total += (uint32_t)m.dy;
            }
            t->squal = m.squal;
            t->status = m.status;
        }
        frame.seq = k;
        frame.t_us = hal_micros();
        n = osp_link_encode_data(&frame, buf, sizeof buf);
        hal_write(buf, n);
    }
    return 0;
}
