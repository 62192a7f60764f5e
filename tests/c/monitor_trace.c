/*
 * The monitor's decisions row by row, printed, for tests/test_c_core.py to compare between
 * builds: OSP_MONITOR_FAST_WINDOW=1 (the window statistic's short form, the window test
 * skipped while its carried bound passes) must decide exactly as =0 (the residuals in every
 * row). Scenarios that exercise the window test: scattered missing readings (the window
 * pattern changes every few rows), a slow bias only the window sees, a spike, a stuck
 * sensor, readings of 40000 counts (the short form's rounding grows with them), whole
 * counts of rounding sensors (the window's own weights), and seven sensors (an odd number:
 * the AVX2 clone's last sensor of no pair); then the thresholds at which window tests near
 * their threshold flip (flip_points). Prints one line per row, one per flip point and, last,
 * "window_alarms N rows N"; on stderr whether the AVX2 clone of the per-row path ran.
 */
#include <math.h>
#include <stdio.h>
#include <stdint.h>
#include <string.h>

#include "osp_monitor.h"

#include "check.h"

static osp_layout lay;
static osp_monitor mon;
static osp_estimator est;
static long window_alarms, rows;

static void run(int rounding, double scale_counts, int window, int n, int n_sensors)
{
    osp_sensor s[8];
    osp_monitor_config cfg;
    double carry[16] = {0};
    int r, j;
    octant(s, 100.0);
    for (j = 0; j < 8; j++) s[j].rounding = rounding;
    if (osp_layout_init(&lay, n_sensors, s) != OSP_OK || osp_monitor_config_init(&cfg, 1e-3, 1e-2) != OSP_OK) return;
    cfg.window = window;
    cfg.hold_off = 20;
    cfg.readmit_after = 10;
    if (osp_monitor_init(&mon, &lay, &cfg) != OSP_OK) return;
    osp_estimator_init(&est, &lay, 1);
    for (r = 0; r < n; r++) {
        double phi[3], c[16];
        osp_sample out;
        osp_decision d;
        phi[0] = scale_counts * (0.004 + 0.002 * sin(0.01 * r));
        phi[1] = scale_counts * 0.003 * cos(0.013 * r);
        phi[2] = scale_counts * 0.001;
        osp_layout_predict(&lay, phi, c);
        for (j = 0; j < 2 * n_sensors; j++) c[j] += 0.35 * 1.7 * urand(); /* ~0.35 counts rms */
        if (r > n / 5 && r < n / 3) c[4] += 0.25;          /* s2's slow bias: the window's */
        if (r == n / 2) c[9] += 40.0;                       /* a spike on s4 */
        if (r > 2 * n / 3 && r < 3 * n / 4) c[12] = c[13] = 0.0; /* s6 stuck at zero */
        if (rounding)
            for (j = 0; j < 2 * n_sensors; j++) { /* whole counts, the remainder carried */
                const double v = c[j] + carry[j], k = floor(v + 0.5);
                carry[j] = v - k;
                c[j] = k;
            }
        for (j = 0; j < n_sensors; j++)
            if (urand() > 0.98) c[2 * j] = c[2 * j + 1] = NAN; /* 1 % missing */
        osp_update_monitored(&est, &mon, c, NULL, &out, &d);
        if (d.flags & OSP_FLAG_SLOW) window_alarms++;
        rows++;
        printf("%d %u %lx %lx %d %.17g %.17g\n", r, out.flags, (unsigned long)d.used, (unsigned long)d.excluded, d.dof,
               d.chi2, out.quat[0]);
    }
}

/* Where the window test's verdict flips, found by bisection on its threshold: for row k of a
 * two-row window (flags only, so the rows before k run alike for any threshold), the largest
 * threshold T of the rows' dof at which row k alarms. Where the window decides (its
 * statistic above the row's) that is the double just below the window statistic as computed
 * in the residual form, near its threshold, so every build must print the same bits (the AVX2
 * clone's four-lane sums once gave another phi there, so other residuals: review). */
static int alarms_at(osp_sensor *s, int n_sensors, int k, int dof, double T, unsigned *flags_k)
{
    osp_monitor_config cfg;
    int r, j;
    rng_state = 88172645463325252ULL; /* every run the same counts */
    if (osp_monitor_config_init(&cfg, 1e-3, 1e-2) != OSP_OK) return -1;
    cfg.window = 2;
    cfg.max_excluded = 0; /* flags only: the tested sensors (and their dof) do not depend on T */
    if (dof > 0) cfg.chi2_threshold[dof] = T;
    if (osp_layout_init(&lay, n_sensors, s) != OSP_OK || osp_monitor_init(&mon, &lay, &cfg) != OSP_OK) return -1;
    osp_estimator_init(&est, &lay, 1);
    for (r = 0; r <= k; r++) {
        double phi[3], c[16];
        osp_sample out;
        osp_decision d;
        phi[0] = 0.004 + 0.002 * sin(0.01 * r);
        phi[1] = 0.003 * cos(0.013 * r);
        phi[2] = 0.001;
        osp_layout_predict(&lay, phi, c);
        for (j = 0; j < 2 * n_sensors; j++) c[j] += 0.35 * 1.7 * urand();
        osp_update_monitored(&est, &mon, c, NULL, &out, &d);
        if (r == k) {
            *flags_k = d.flags;
            return dof > 0 ? (d.flags & OSP_FLAG_ALARM) != 0 : d.dof;
        }
    }
    return -1;
}

static void flip_points(int n_sensors)
{
    osp_sensor s[8];
    unsigned f;
    int k;
    octant(s, 100.0);
    for (k = 10; k < 250; k += 12) {
        const int dof = alarms_at(s, n_sensors, k, 0, 0.0, &f); /* the rows' dof (all sensors) */
        /* Positive doubles are ordered as their bit patterns: bisect those. */
        uint64_t lo = 0x0010000000000000ULL /* alarms at the smallest normal */, hi = 0x4340000000000000ULL /* 2^53 */;
        double T;
        while (hi - lo > 1) {
            const uint64_t mid = lo + (hi - lo) / 2;
            memcpy(&T, &mid, sizeof T);
            if (alarms_at(s, n_sensors, k, dof, T, &f) == 1)
                lo = mid;
            else
                hi = mid;
        }
        memcpy(&T, &lo, sizeof T);
        (void)alarms_at(s, n_sensors, k, dof, T, &f);
        printf("flip %d %d %a %u\n", n_sensors, k, T, f);
    }
}

int main(void)
{
    run(0, 1.0, 50, 6000, 8);
    run(0, 100.0, 50, 3000, 8); /* ~40000 counts per reading */
    run(1, 1.0, 50, 4000, 8);
    run(0, 1.0, 7, 3000, 8);
    run(1, 1.0, 50, 2000, 7); /* an odd number of sensors (the AVX2 clone's pairs and their last one) */
    flip_points(8);
    flip_points(7);
    printf("window_alarms %ld rows %ld\n", window_alarms, rows);
    fprintf(stderr, "avx2 %d\n", mon.avx2); /* the clone that ran (tests/test_c_core.py) */
    return failures + checks; /* check.h's counters: unused here */
}
