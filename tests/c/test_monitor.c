/*
 * Unit tests of the C integrity monitor (csrc/osp_monitor.c) against values known
 * independently of it: chi-square quantiles in closed form, the residual statistic
 * recomputed here by an explicit weighted least-squares solve (over more sensor patterns
 * than the monitor's cache holds), and the state machine's timing (exclusion in the
 * fault's first sample, hold-off, re-admission) worked out by hand from the header's
 * rules. Run by tests/test_c_core.py (also under ASan/UBSan). Exit status 0 iff all pass.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "osp_monitor.h"

#include "check.h"

/* The statistics' tolerance: double rounding, or (OSP_MONITOR_FLOAT, the Cortex-M4F build)
 * float residuals of counts up to ~500: 2^-24 * 500 / sigma, relative, with margin. */
#if OSP_MONITOR_FLOAT
#define CHI2_REL 1e-3
#else
#define CHI2_REL 1e-9
#endif


static osp_layout lay;
static osp_monitor mon;
static osp_estimator est;

/* Counts of a random increment of up to ~0.5 deg per axis, with noise of up to
 * `noise` counts (uniform), for every sensor. */
static void row(double counts[16], double phi[3], double noise)
{
    int j;
    for (j = 0; j < 3; j++) phi[j] = urand() * 0.01;
    osp_layout_predict(&lay, phi, counts);
    for (j = 0; j < 16; j++) counts[j] += noise * urand();
}

static void setup(int window, int hold_off, int readmit_after, int max_excluded)
{
    osp_monitor_config cfg;
    CHECK(osp_monitor_config_init(&cfg, 1e-4, 1e-3) == OSP_OK);
    cfg.window = window;
    cfg.hold_off = hold_off;
    cfg.readmit_after = readmit_after;
    cfg.max_excluded = max_excluded;
    CHECK(osp_monitor_init(&mon, &lay, &cfg) == OSP_OK);
    osp_estimator_init(&est, &lay, 0);
}

/* ------------------------------------------------------------------ quantiles */

static void test_quantiles(void)
{
    static const double ps[] = {1e-12, 1e-6, 1e-4, 1e-3, 0.05, 0.5, 0.9, 0.999999};
    size_t k;
    osp_monitor_config cfg;
    for (k = 0; k < sizeof ps / sizeof ps[0]; k++) {
        const double p = ps[k];
        /* 2 dof: the exponential law, x = -2 ln p. */
        /* (p near 1 too: for p > 1/2 the quantile solves P = 1 - p, exact in double) */
        CHECK_CLOSE(osp_chi2_isf(p, 2) / (-2.0 * log(p)), 1.0, 1e-13);
        /* 1 dof: P(X > x) = erfc(sqrt(x / 2)). */
        CHECK_CLOSE(erfc(sqrt(0.5 * osp_chi2_isf(p, 1))) / p, 1.0, 1e-11);
        /* 4 dof: P(X > x) = (1 + x/2) exp(-x/2). */
        {
            const double x = osp_chi2_isf(p, 4);
            CHECK_CLOSE((1 + 0.5 * x) * exp(-0.5 * x) / p, 1.0, 1e-11);
        }
    }
    CHECK_CLOSE(osp_chi2_isf(0.05, 1), 3.841458820694124, 1e-12); /* the textbook 3.84 */
    CHECK(isnan(osp_chi2_isf(0.0, 3)) && isnan(osp_chi2_isf(1.0, 3)) && isnan(osp_chi2_isf(0.5, 0)));
    /* quantiles rise with the dof */
    for (k = 1; k < 2 * OSP_MAX_SENSORS - 1; k++) CHECK(osp_chi2_isf(1e-4, (int)k + 1) > osp_chi2_isf(1e-4, (int)k));
    CHECK(osp_monitor_config_init(&cfg, 1e-4, 1e-3) == OSP_OK);
    CHECK(cfg.fault_threshold_2dof == cfg.chi2_threshold[2] && cfg.consistent_threshold_2dof < cfg.fault_threshold_2dof);
    CHECK(cfg.window == (OSP_MONITOR_MAX_WINDOW < 50 ? OSP_MONITOR_MAX_WINDOW : 50) && cfg.max_excluded == 2);
    CHECK(osp_monitor_config_init(&cfg, 0.0, 1e-3) == OSP_EINVAL);
}

/* ------------------------------------------------------------------ the statistic */

/* chi2 of the sensors in mask by normal equations, written out here. */
static double chi2_explicit(const double c[16], uint32_t mask)
{
    double M[3][3] = {{0}}, b[3] = {0}, phi[3], x2 = 0.0;
    int i, a, j, k;
    for (i = 0; i < 8; i++) {
        if (!((mask >> i) & 1u)) continue;
        for (a = 0; a < 2; a++) {
            const double *B = lay.reading_counts_per_rad[i][a], w = lay.weight_per_count2[i];
            for (j = 0; j < 3; j++) {
                b[j] += w * B[j] * c[2 * i + a];
                for (k = 0; k < 3; k++) M[j][k] += w * B[j] * B[k];
            }
        }
    }
    /* Cramer's rule */
    {
        const double det = M[0][0] * (M[1][1] * M[2][2] - M[1][2] * M[2][1]) -
                           M[0][1] * (M[1][0] * M[2][2] - M[1][2] * M[2][0]) +
                           M[0][2] * (M[1][0] * M[2][1] - M[1][1] * M[2][0]);
        for (k = 0; k < 3; k++) {
            double T[3][3];
            memcpy(T, M, sizeof T);
            for (j = 0; j < 3; j++) T[j][k] = b[j];
            phi[k] = (T[0][0] * (T[1][1] * T[2][2] - T[1][2] * T[2][1]) - T[0][1] * (T[1][0] * T[2][2] - T[1][2] * T[2][0]) +
                      T[0][2] * (T[1][0] * T[2][1] - T[1][1] * T[2][0])) /
                     det;
        }
    }
    for (i = 0; i < 8; i++) {
        if (!((mask >> i) & 1u)) continue;
        for (a = 0; a < 2; a++) {
            const double *B = lay.reading_counts_per_rad[i][a];
            const double r = c[2 * i + a] - (B[0] * phi[0] + B[1] * phi[1] + B[2] * phi[2]);
            x2 += lay.weight_per_count2[i] * r * r;
        }
    }
    return x2;
}

static void test_statistic_over_many_patterns(void)
{
    int n, i, seen = 0;
    uint32_t masks_seen[64] = {0};
    setup(0, 50, 25, 2);
    CHECK(mon.can_isolate && mon.exclusion && mon.undetectable == 0);
    for (n = 0; n < 2000; n++) {
        double c[16], phi[3];
        osp_decision d;
        uint32_t valid = 0;
        row(c, phi, 0.3);
        /* 0-3 sensors missing at random: dozens of patterns, more than the cache holds */
        for (i = 0; i < 8; i++)
            if (urand() > 0.75) c[2 * i] = c[2 * i + 1] = NAN;
            else valid |= 1u << i;
        osp_monitor_step(&mon, c, NULL, &d);
        CHECK(d.excluded == 0 && d.used == valid);
        {
            osp_gain g;
            osp_layout_gain(&lay, valid, &g);
            if (!g.solved) {
                CHECK(isnan(d.chi2) && d.dof == 0 && d.flags == 0);
                continue;
            }
        }
        {
            int k, popc = 0;
            for (k = 0; k < 8; k++) popc += (valid >> k) & 1;
            CHECK(d.dof == 2 * popc - 3);
            CHECK(d.flags == (d.dof < 1 ? OSP_FLAG_UNMONITORED : 0u));
            CHECK_CLOSE(d.chi2, chi2_explicit(c, valid), CHI2_REL * (1 + d.chi2));
            for (k = 0; k < seen && masks_seen[k] != valid; k++) {}
            if (k == seen && seen < 64) masks_seen[seen++] = valid;
        }
    }
    CHECK(seen > OSP_MONITOR_CACHE + 10);
}

/* ------------------------------------------------------------------ state machine */

static void test_spike_exclusion_hold_off_and_readmission(void)
{
    /* A spike on s4 in row 10 only, no window test: excluded in row 10, then every row is
     * consistent evidence (good 1, 2, ...) while hold counts 5 -> 0; in row 15 hold reaches
     * 0 with good = 5 >= 3: re-admitted from row 16. So excluded in rows 10..15. */
    int n;
    setup(0, 5, 3, 2);
    for (n = 0; n < 30; n++) {
        double c[16], phi[3];
        osp_decision d;
        osp_sample out;
        row(c, phi, 0.3);
        if (n == 10) c[6] += 40.0, c[7] -= 25.0;
        osp_update_monitored(&est, &mon, c, NULL, &out, &d);
        CHECK(d.excluded == ((n >= 10 && n <= 15) ? 0x08u : 0u));
        CHECK(d.used == (0xFFu & ~d.excluded));
        CHECK(out.n_used == (d.excluded ? 7 : 8) && out.flags == d.flags);
        CHECK(d.flags == (n == 10 ? OSP_FLAG_ALARM : 0u));
        CHECK(d.dof == (d.excluded ? 11 : 13));
        if (n == 10) CHECK_CLOSE(d.chi2, chi2_explicit(c, 0xF7u), CHI2_REL * (1 + d.chi2));
        /* with s4 out, the increment is that of the healthy sensors */
        CHECK_CLOSE(out.phi_rad[0], phi[0], 1e-5);
    }
    /* hold_off 0: excluded in the fault's row and re-admitted after readmit_after rows */
    setup(0, 0, 3, 2);
    for (n = 0; n < 20; n++) {
        double c[16], phi[3];
        osp_decision d;
        row(c, phi, 0.3);
        if (n == 4) c[0] += 30.0;
        osp_monitor_step(&mon, c, NULL, &d);
        CHECK(d.excluded == ((n >= 4 && n <= 7) ? 0x01u : 0u));
    }
}

static void test_stuck_sensor_stays_out_while_faulty(void)
{
    /* s2 frozen at its last value from row 20 to 59: every row of the fault is fresh
     * evidence (its prediction error is large), so it stays out; after the fault the
     * default hold-off (50) and window (50) keep it out for 50 more rows at least. */
    double stuck[2] = {0, 0};
    int n, out_after = 0;
    setup(50, 50, 25, 2);
    for (n = 0; n < 300; n++) {
        double c[16], phi[3];
        osp_decision d;
        row(c, phi, 0.3);
        if (n < 20) stuck[0] = c[2], stuck[1] = c[3];
        else if (n < 60) c[2] = stuck[0], c[3] = stuck[1];
        osp_monitor_step(&mon, c, NULL, &d);
        if (n < 20) CHECK(d.excluded == 0 && d.flags == 0);
        if (n >= 20 && n < 60) CHECK(d.excluded == 0x02u && !(d.flags & OSP_FLAG_UNRESOLVED));
        if (n >= 60 && (d.excluded & 0x02u)) out_after++;
        if (n >= 250) CHECK(d.excluded == 0);
    }
    CHECK(out_after >= 50 && out_after <= 50 + 50 + 25);
}

static void test_two_and_three_faults(void)
{
    int n;
    setup(0, 50, 25, 2);
    for (n = 0; n < 20; n++) {
        double c[16], phi[3];
        osp_decision d;
        row(c, phi, 0.3);
        if (n >= 5) {
            c[2] += 35.0;               /* s2 */
            c[11] -= 60.0;              /* s6 */
            if (n >= 10) c[14] += 50.0; /* s8: a third fault, one more than max_excluded */
        }
        osp_monitor_step(&mon, c, NULL, &d);
        if (n < 5) CHECK(d.excluded == 0 && d.flags == 0);
        if (n >= 5 && n < 10) CHECK(d.excluded == 0x22u && d.flags == 0u + (n == 5 ? OSP_FLAG_ALARM : 0u));
        if (n >= 10) {
            CHECK(d.excluded == 0x22u);
            CHECK(d.flags == (OSP_FLAG_ALARM | OSP_FLAG_UNRESOLVED));
        }
    }
}

static void test_missing_and_gated_readings(void)
{
    double c[16], phi[3], squal[8] = {100, 100, 100, 100, 100, 100, 100, 100};
    osp_decision d;
    osp_monitor_config cfg;
    setup(0, 50, 25, 2);
    row(c, phi, 0.3);
    c[4] = NAN; /* s3: no reading (dx NaN is enough) */
    osp_monitor_step(&mon, c, NULL, &d);
    CHECK(d.used == 0xFBu && d.excluded == 0 && d.dof == 11 && d.flags == 0);
    /* two sensors only: 1 dof; one sensor: unobservable (the estimator flags it) */
    row(c, phi, 0.3);
    {
        int i;
        for (i = 2; i < 8; i++) c[2 * i] = c[2 * i + 1] = NAN;
    }
    osp_monitor_step(&mon, c, NULL, &d);
    CHECK(d.used == 0x03u && d.dof == 1 && d.flags == 0);
    c[2] = INFINITY;
    osp_monitor_step(&mon, c, NULL, &d);
    CHECK(d.used == 0x01u && d.dof == 0 && isnan(d.chi2) && d.flags == 0);
    /* squal gate: below min_squal is no reading, NaN squal is "not logged" */
    cfg = mon.cfg;
    cfg.min_squal = 20.0;
    CHECK(osp_monitor_init(&mon, &lay, &cfg) == OSP_OK);
    row(c, phi, 0.3);
    c[8] = c[9] = 0.0; /* s5 lost tracking: zeros ... */
    squal[4] = 4.0;    /* ... and says so */
    squal[5] = NAN;
    osp_monitor_step(&mon, c, squal, &d);
    CHECK(d.used == 0xEFu && d.excluded == 0 && d.flags == 0);
    squal[4] = 100.0; /* the same zeros, not gated: caught and excluded */
    osp_monitor_step(&mon, c, squal, &d);
    CHECK(d.excluded == 0x10u && d.flags == OSP_FLAG_ALARM);
}

static void test_window_finds_a_small_bias(void)
{
    /* +0.6 count on s7's dx from row 0 on: its single-row statistic is ~3 (far below the
     * 13-dof threshold ~39.3), the window's over 50 rows ~150. The sensor joins the window
     * test once it has read 50 rows, i.e. in row 49: caught there, flagged SLOW. */
    int n;
    setup(50, 50, 25, 2);
    for (n = 0; n < 60; n++) {
        double c[16], phi[3];
        osp_decision d;
        row(c, phi, 0.1);
        c[12] += 0.6;
        osp_monitor_step(&mon, c, NULL, &d);
        if (n < 49) CHECK(d.excluded == 0 && d.flags == 0);
        if (n == 49) CHECK(d.excluded == 0x40u && d.flags == (OSP_FLAG_ALARM | OSP_FLAG_SLOW));
        if (n > 49) CHECK(d.excluded == 0x40u && d.flags == 0);
    }
    /* without the window test it is never found */
    setup(0, 50, 25, 2);
    for (n = 0; n < 200; n++) {
        double c[16], phi[3];
        osp_decision d;
        row(c, phi, 0.1);
        c[12] += 0.6;
        osp_monitor_step(&mon, c, NULL, &d);
        CHECK(d.excluded == 0 && d.flags == 0);
    }
}

static void test_layout_that_cannot_isolate(void)
{
    /* Three sensors on the x, y, z axes: 3 redundant readings, faults detectable but
     * not isolable. The monitor flags and never excludes. */
    osp_sensor s[3];
    osp_layout l3;
    osp_monitor m3;
    osp_monitor_config cfg;
    osp_decision d;
    double c[6], phi[3] = {0.003, -0.002, 0.001};
    int i;
    memset(s, 0, sizeof s);
    for (i = 0; i < 3; i++) {
        s[i].position_mm[i] = 100.0;
        s[i].x_axis[(i + 1) % 3] = 1.0;
        s[i].y_axis[(i + 2) % 3] = 1.0;
        s[i].counts_per_mm = 393.7;
        s[i].noise_mm = 0.0009;
        s[i].scale[0] = s[i].scale[1] = 1.0;
    }
    CHECK(osp_layout_init(&l3, 3, s) == OSP_OK);
    CHECK(osp_monitor_config_init(&cfg, 1e-4, 1e-3) == OSP_OK);
    CHECK(osp_monitor_init(&m3, &l3, &cfg) == OSP_OK);
    CHECK(!m3.can_isolate && !m3.exclusion && m3.undetectable == 0);
    osp_layout_predict(&l3, phi, c);
    osp_monitor_step(&m3, c, NULL, &d);
    CHECK(d.used == 0x7u && d.dof == 3 && d.flags == 0);
    c[0] += 50.0;
    osp_monitor_step(&m3, c, NULL, &d);
    CHECK(d.used == 0x7u && d.excluded == 0 && d.flags == (OSP_FLAG_ALARM | OSP_FLAG_UNRESOLVED));
}

static void test_bad_settings(void)
{
    osp_monitor_config cfg;
    CHECK(osp_monitor_config_init(&cfg, 1e-4, 1e-3) == OSP_OK);
    cfg.window = OSP_MONITOR_MAX_WINDOW + 1;
    CHECK(osp_monitor_init(&mon, &lay, &cfg) == OSP_EINVAL);
    cfg.window = 10;
    cfg.hold_off = -1;
    CHECK(osp_monitor_init(&mon, &lay, &cfg) == OSP_EINVAL);
    cfg.hold_off = 5;
    cfg.chi2_threshold[13] = NAN;
    CHECK(osp_monitor_init(&mon, &lay, &cfg) == OSP_EINVAL);
}

int main(void)
{
    osp_sensor s[8];
    octant(s, 100.0);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    test_quantiles();
    test_statistic_over_many_patterns();
    test_spike_exclusion_hold_off_and_readmission();
    test_stuck_sensor_stays_out_while_faulty();
    test_two_and_three_faults();
    test_missing_and_gated_readings();
    test_window_finds_a_small_bias();
    test_layout_that_cannot_isolate();
    test_bad_settings();
    printf("sizeof(osp_monitor) = %lu bytes (OSP_MAX_SENSORS %d, OSP_MONITOR_MAX_WINDOW %d)\n",
           (unsigned long)sizeof(osp_monitor), OSP_MAX_SENSORS, OSP_MONITOR_MAX_WINDOW);
    printf("%d checks, %d failures\n", checks, failures);
    return failures != 0;
}
