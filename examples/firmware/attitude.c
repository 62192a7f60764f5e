/*
 * Minimal firmware-style use of the optosphere C core: a sensor table, one layout, one
 * integrity monitor and one estimator in static memory, counts in, attitude out. No heap,
 * nothing but a C compiler:
 *
 *     cc -std=c99 -O2 -I../../csrc attitude.c ../../csrc/optosphere.c ../../csrc/osp_monitor.c -lm -o attitude
 *
 * (or `make`). Two modes:
 *
 *   ./attitude            demo: the shell turns 0.1 deg per sample about z for 900 samples,
 *                         the "sensors" report whole counts (keeping the sub-count remainder,
 *                         as real ones do); s3 gives no reading for samples 300..399 (data,
 *                         not a fault), and s5 loses tracking and reports zeros for samples
 *                         450..649 (a fault: the monitor excludes it and re-admits it after
 *                         it recovers). Prints every 100th sample and the first faulty one.
 *                         It ends at psi_z = 90 deg; the last column shows what an estimator
 *                         without monitoring makes of the same counts.
 *   ./attitude -          reads lines of 16 numbers (dx, dy of s1..s8, counts; `nan` = no
 *                         reading) from stdin, prints one attitude line per input line.
 *
 * Output columns: sample, qw qx qy qz, psi_z psi_y psi_x (deg), 1-sigma of the total
 * attitude error (deg), sensors used, flags (1 unsolved: too few sensors; 2 alarm: a fault
 * was detected; 4 unresolved; 8 unmonitored; 16 found by the window test; 32 after an
 * unsolved sample: the attitude lacks that rotation), excluded sensors
 * (bit mask, s1 = 1, s2 = 2, s3 = 4, ...), chi2 and its degrees of freedom, and psi_z (deg)
 * of a second estimator that uses every reading (no monitoring).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "optosphere.h"
#include "osp_monitor.h"

#define N_SENSORS 8

/* The paper's octant layout at 100 mm, 10000 CPI (docs/conventions.md §2), as a layout file would give it.
 * A calibrated instrument fills in misalignment_deg and scale from `optosphere calibrate`. */
static const osp_sensor SENSORS[N_SENSORS] = {
    /* position_mm, x_axis, y_axis, counts_per_mm, noise_mm, misalignment_deg, scale, rounding, calibration_cov */
    {{57.735026918962582, 57.735026918962582, 57.735026918962582}, {-0.40824829046386302, -0.40824829046386302, 0.81649658092772603}, {-0.70710678118654757, 0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{-57.735026918962582, 57.735026918962582, 57.735026918962582}, {0.40824829046386302, -0.40824829046386302, 0.81649658092772603}, {-0.70710678118654757, -0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{-57.735026918962582, -57.735026918962582, 57.735026918962582}, {0.40824829046386302, 0.40824829046386302, 0.81649658092772603}, {0.70710678118654757, -0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{57.735026918962582, -57.735026918962582, 57.735026918962582}, {-0.40824829046386302, 0.40824829046386302, 0.81649658092772603}, {0.70710678118654757, 0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{57.735026918962582, 57.735026918962582, -57.735026918962582}, {0.40824829046386302, 0.40824829046386302, 0.81649658092772603}, {-0.70710678118654757, 0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{-57.735026918962582, 57.735026918962582, -57.735026918962582}, {-0.40824829046386302, 0.40824829046386302, 0.81649658092772603}, {-0.70710678118654757, -0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{-57.735026918962582, -57.735026918962582, -57.735026918962582}, {-0.40824829046386302, -0.40824829046386302, 0.81649658092772603}, {0.70710678118654757, -0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
    {{57.735026918962582, -57.735026918962582, -57.735026918962582}, {0.40824829046386302, -0.40824829046386302, 0.81649658092772603}, {0.70710678118654757, 0.70710678118654757, 0}, 10000.0 / 25.4, 0.0009, 0.0, {1.0, 1.0}, 0, {{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}},
};

/* Caller-owned state: static here, as in firmware (the stack would do as well). */
static osp_layout layout;
static osp_estimator estimator;
static osp_monitor monitor;     /* ~21 KB with OSP_MAX_SENSORS 16 (11 KB with 8): the window ring */
static osp_estimator unmonitored; /* for comparison only */

static void print_sample(unsigned long n, const osp_sample *s, const osp_decision *d, const osp_sample *raw)
{
    const double sigma_deg =
        sqrt(s->cov_c_rad2[0][0] + s->cov_c_rad2[1][1] + s->cov_c_rad2[2][2]) * 180.0 / 3.14159265358979323846;
    printf("%lu %.12f %.12f %.12f %.12f %.6f %.6f %.6f %.3e %d %u %lu %.3f %d %.6f\n", n, s->quat[0], s->quat[1],
           s->quat[2], s->quat[3], s->euler_deg[0], s->euler_deg[1], s->euler_deg[2], sigma_deg, s->n_used, s->flags,
           (unsigned long)d->excluded, d->chi2, d->dof, raw->euler_deg[0]);
}

/* One sample: the monitor decides which sensors to use, the estimator solves from those. */
static void process(unsigned long n, const double counts[], int print)
{
    osp_sample out, raw;
    osp_decision dec;
    osp_update_monitored(&estimator, &monitor, counts, NULL /* no squal */, &out, &dec);
    osp_update(&unmonitored, counts, &raw);
    if (print) print_sample(n, &out, &dec, &raw);
}

static int run_demo(void)
{
    const double step_rad[3] = {0.0, 0.0, 0.1 * 3.14159265358979323846 / 180.0};
    double exact[2 * N_SENSORS], total[2 * N_SENSORS] = {0}, reported[2 * N_SENSORS] = {0};
    double counts[2 * N_SENSORS];
    unsigned long n;
    int j;
    osp_layout_predict(&layout, step_rad, exact); /* what the sensors see per sample */
    for (n = 1; n <= 900; n++) {
        /* A real sensor reports whole counts and keeps the remainder for the next read. */
        for (j = 0; j < 2 * N_SENSORS; j++) {
            total[j] += exact[j];
            counts[j] = floor(total[j] + 0.5) - reported[j];
            reported[j] += counts[j];
        }
        if (n >= 300 && n < 400) counts[4] = counts[5] = NAN; /* s3: no valid reading */
        if (n >= 450 && n < 650) counts[8] = counts[9] = 0.0;  /* s5: lost tracking, reports 0 */
        process(n, counts, n % 100 == 0 || n == 450);
    }
    return 0;
}

static int run_stdin(void)
{
    char line[1024];
    unsigned long n = 0;
    while (fgets(line, sizeof line, stdin) != NULL) {
        double counts[2 * N_SENSORS];
        char *p = line, *end;
        int j;
        if (line[0] == '#' || line[0] == '\n') continue;
        for (j = 0; j < 2 * N_SENSORS; j++) {
            while (*p == ',' || *p == ' ' || *p == '\t') p++;
            counts[j] = strtod(p, &end); /* accepts "nan" */
            if (end == p) {
                fprintf(stderr, "line %lu: expected %d numbers\n", n + 1, 2 * N_SENSORS);
                return 2;
            }
            p = end;
        }
        process(++n, counts, 1);
    }
    return 0;
}

int main(int argc, char **argv)
{
    const int st = osp_layout_init(&layout, N_SENSORS, SENSORS);
    if (st != OSP_OK) {
        fprintf(stderr, "layout rejected (status %d)\n", st);
        return 1;
    }
    osp_monitor_config cfg;
    /* Thresholds on the target: chi-square quantiles for a false-alarm probability of 1e-4
     * per sample (and 1e-3 for "consistent"), the defaults of optosphere.MonitorConfig. */
    if (osp_monitor_config_init(&cfg, 1e-4, 1e-3) != OSP_OK || osp_monitor_init(&monitor, &layout, &cfg) != OSP_OK) {
        fprintf(stderr, "monitor rejected\n");
        return 1;
    }
    if (!monitor.can_isolate) fprintf(stderr, "warning: this layout cannot isolate faulty sensors\n");
    osp_estimator_init(&estimator, &layout, 1 /* with covariance */);
    osp_estimator_init(&unmonitored, &layout, 0);
    if (argc > 1 && strcmp(argv[1], "-") == 0) return run_stdin();
    return run_demo();
}
