/*
 * The C core as firmware runs it, the same program on the build machine and on the
 * Cortex-M4F / M7 targets under QEMU (tests/test_targets.py compares the two, and
 * benchmarks/bench_targets.py reports the figures): the octant layout, 8 sensors, 2000
 * samples of whole counts (remainder carried) with noise, random dropouts, one sensor that
 * loses tracking (zeros) and one that sticks at its last reading.
 *
 * Prints, with printf (newlib's on the targets, through semihosting):
 *   row K <hex of the doubles and integers of the monitored estimate of sample K> INSNS
 *   raw K <hex of the unmonitored estimate (osp_update) of sample K>
 *   cost NAME CALLS MEAN MAX     instructions per call (QEMU; 0 on the host)
 *   stack NAME BYTES             deepest stack use of the entry point (painting; 0 on host)
 *   done CHECKS FAILURES
 * Doubles print as their 64 bits in hex, so the comparison sees every bit.
 * The input is generated with integer arithmetic only, so it is bit-identical everywhere.
 */
#include <string.h>

#include "board.h"
#include "osp_monitor.h"

#include "check.h"

#define N_SENSORS 8
#define N_ROWS 2000

static osp_layout layout;
static osp_monitor monitor, monitor_e;
static osp_estimator est, est_e, raw_est;

typedef struct {
    const char *name;
    unsigned long calls;
    unsigned long long total;
    unsigned long max;
    unsigned long stack;
} cost;

enum { C_LAYOUT, C_CONFIG, C_MONITOR_INIT, C_ESTIMATOR_INIT, C_UPDATE, C_MONITORED, C_MONITORED_EULER, C_GAIN, C_ISF,
       N_COSTS };
static cost costs[N_COSTS] = {{"osp_layout_init", 0, 0, 0, 0},         {"osp_monitor_config_init", 0, 0, 0, 0},
                              {"osp_monitor_init", 0, 0, 0, 0},        {"osp_estimator_init", 0, 0, 0, 0},
                              {"osp_update", 0, 0, 0, 0},              {"osp_update_monitored", 0, 0, 0, 0},
                              {"osp_update_monitored+euler", 0, 0, 0, 0},
                              {"osp_layout_gain", 0, 0, 0, 0},         {"osp_chi2_isf", 0, 0, 0, 0}};

/* Around each measured call: paint the stack, read the counter; after it, the other way. */
static uint32_t t_start;
static void begin(void)
{
    osp_board_stack_paint();
    t_start = osp_board_insns();
}
static uint32_t last_insns;
static void end(int which)
{
    const uint32_t t = osp_board_insns() - t_start;
    const uint32_t s = osp_board_stack_used();
    cost *c = &costs[which];
    last_insns = t;
    c->calls++;
    c->total += t;
    if (t > c->max) c->max = t;
    if (s > c->stack) c->stack = s;
}

static void hex(double v)
{
    uint64_t u;
    memcpy(&u, &v, sizeof u);
    printf(" %08lx%08lx", (unsigned long)(u >> 32), (unsigned long)(u & 0xFFFFFFFFu));
}

/* Integer-only generator: the same numbers on every machine. */
static uint64_t lcg_state = 0x9E3779B97F4A7C15ull;
static double lcg(void) /* uniform in [-0.5, 0.5), 2^-53 steps */
{
    lcg_state = lcg_state * 6364136223846793005ull + 1442695040888963407ull;
    return (double)(lcg_state >> 11) / 9007199254740992.0 - 0.5;
}

int main(void)
{
    osp_sensor s[N_SENSORS];
    osp_monitor_config cfg;
    double rate[3] = {0.0, 0.0, 0.0}, exact[2 * N_SENSORS], total[2 * N_SENSORS] = {0}, sent[2 * N_SENSORS] = {0};
    double counts[2 * N_SENSORS], last_s2[2] = {0.0, 0.0};
    int k, j, st;
    (void)urand; /* check.h's other generator */
    octant(s, 100.0);
    /* The layout's noise as a whole-count sensor has it: 0.35 counts white and the rounding
     * of the carried remainder (variance 1/6 count^2), 0.54 counts = 0.00137 mm. */
    for (j = 0; j < N_SENSORS; j++) s[j].noise_mm = sqrt(0.35 * 0.35 + 1.0 / 6.0) / s[j].counts_per_mm;

    begin();
    st = osp_layout_init(&layout, N_SENSORS, s);
    end(C_LAYOUT);
    CHECK(st == OSP_OK);
    begin();
    st = osp_monitor_config_init(&cfg, 1e-4, 1e-3);
    end(C_CONFIG);
    CHECK(st == OSP_OK);
    begin();
    st = osp_monitor_init(&monitor, &layout, &cfg);
    end(C_MONITOR_INIT);
    CHECK(st == OSP_OK && monitor.can_isolate);
    begin();
    osp_estimator_init(&est, &layout, 1);
    end(C_ESTIMATOR_INIT);
    osp_estimator_init(&raw_est, &layout, 1);
    /* Firmware that sends quaternions: no Euler angles per sample (est.with_euler = 0);
     * est_e, the same with them, shows what they cost. */
    est.with_euler = 0;
    osp_estimator_init(&est_e, &layout, 1);
    CHECK(osp_monitor_init(&monitor_e, &layout, &cfg) == OSP_OK);
    {
        double x;
        osp_gain g;
        begin();
        x = osp_chi2_isf(1e-4, 13);
        end(C_ISF);
        hex(x);
        begin();
        osp_layout_gain(&layout, 0xEFu, &g);
        end(C_GAIN);
        CHECK(g.solved);
        printf("\n");
    }

    for (k = 1; k <= N_ROWS; k++) {
        osp_sample out, raw;
        osp_decision dec;
        double phi[3];
        uint32_t row_insns;
        /* Rate: a random walk up to ~0.6 rad/s per axis at 1 kHz (1e-3 s per sample). */
        for (j = 0; j < 3; j++) {
            rate[j] += 2e-5 * lcg();
            if (rate[j] > 6e-4) rate[j] = 6e-4;
            if (rate[j] < -6e-4) rate[j] = -6e-4;
            phi[j] = rate[j];
        }
        osp_layout_predict(&layout, phi, exact);
        for (j = 0; j < 2 * N_SENSORS; j++) {
            /* white noise of 0.35 counts (a sum of two uniforms), then whole counts */
            total[j] += exact[j] + 0.35 * 2.4494897 * (lcg() + lcg());
            counts[j] = floor(total[j] + 0.5) - sent[j];
            sent[j] += counts[j];
        }
        for (j = 0; j < N_SENSORS; j++)
            if (lcg() < -0.48) counts[2 * j] = counts[2 * j + 1] = NAN; /* 2 % dropouts */
        if (k >= 800 && k < 1200) counts[8] = counts[9] = 0.0;          /* s5 loses tracking */
        if (k >= 1500 && k < 1600) {                                     /* s2 sticks */
            counts[2] = last_s2[0];
            counts[3] = last_s2[1];
        } else if (counts[2] == counts[2]) {
            last_s2[0] = counts[2];
            last_s2[1] = counts[3];
        }
        begin();
        osp_update_monitored(&est, &monitor, counts, NULL, &out, &dec);
        end(C_MONITORED);
        row_insns = last_insns;
        {
            osp_sample out_e;
            osp_decision dec_e;
            int a;
            begin();
            osp_update_monitored(&est_e, &monitor_e, counts, NULL, &out_e, &dec_e);
            end(C_MONITORED_EULER);
            for (a = 0; a < 4; a++) CHECK(out_e.quat[a] == out.quat[a] || out.quat[a] != out.quat[a]);
            CHECK(dec_e.excluded == dec.excluded && dec_e.flags == dec.flags);
            CHECK(out.euler_deg[0] != out.euler_deg[0]); /* not computed: NaN */
            memcpy(out.euler_deg, out_e.euler_deg, sizeof out.euler_deg);
            memcpy(out.sigma_euler_deg, out_e.sigma_euler_deg, sizeof out.sigma_euler_deg);
        }
        begin();
        osp_update(&raw_est, counts, &raw);
        end(C_UPDATE);
        printf("row %d", k);
        for (j = 0; j < 4; j++) hex(out.quat[j]);
        for (j = 0; j < 3; j++) hex(out.euler_deg[j]);
        for (j = 0; j < 3; j++) hex(out.sigma_euler_deg[j]);
        for (j = 0; j < 3; j++) hex(out.phi_rad[j]);
        hex(dec.chi2);
        printf(" %u %lu %lu %d %lu\nraw %d", out.flags, (unsigned long)dec.excluded, (unsigned long)dec.used, dec.dof,
               (unsigned long)row_insns, k);
        for (j = 0; j < 4; j++) hex(raw.quat[j]);
        for (j = 0; j < 3; j++) hex(raw.sigma_euler_deg[j]);
        printf(" %u\n", raw.flags);
    }
    for (j = 0; j < N_COSTS; j++)
        printf("cost %s %lu %lu %lu\n", costs[j].name, costs[j].calls,
               costs[j].calls ? (unsigned long)(costs[j].total / costs[j].calls) : 0ul, costs[j].max);
    for (j = 0; j < N_COSTS; j++) printf("stack %s %lu\n", costs[j].name, costs[j].stack);
    printf("sizeof osp_layout %lu osp_estimator %lu osp_monitor %lu osp_monitor_config %lu\n",
           (unsigned long)sizeof(osp_layout), (unsigned long)sizeof(osp_estimator), (unsigned long)sizeof(osp_monitor),
           (unsigned long)sizeof(osp_monitor_config));
    printf("done %d %d\n", checks, failures);
    return failures != 0;
}
