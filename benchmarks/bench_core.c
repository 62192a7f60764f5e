/*
 * Plain C loop over the optosphere core, the baseline of benchmarks/bench_core.py (which
 * writes the input file, compiles this program with the extension's optimisation flags
 * and runs it). Not part of the library: it may use the heap and stdio.
 *
 *   bench_core estimate FILE REPEATS   FILE: n, N, with_cov, N x 15 sensor values, n*N*2 counts
 *   bench_core monitored FILE REPEATS  the same, through osp_run_monitored (default monitor
 *                                      settings, thresholds from osp_chi2_isf)
 *   bench_core rls FILE REPEATS        FILE: n, p, lam, x0 (p), P0 (p*p), A (n*2*p), y (n*2), w (n)
 *
 * Prints "samples_per_s <best of REPEATS>" and a checksum (so the work cannot be elided and
 * the Python side can check it got the same result).
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "optosphere.h"
#include "osp_monitor.h"

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double *read_all(const char *path, size_t *count)
{
    FILE *f = fopen(path, "rb");
    long len;
    double *buf;
    if (f == NULL || fseek(f, 0, SEEK_END) != 0 || (len = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(2);
    }
    buf = malloc((size_t)len);
    if (buf == NULL || fread(buf, 1, (size_t)len, f) != (size_t)len) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(2);
    }
    fclose(f);
    *count = (size_t)len / sizeof(double);
    return buf;
}

static int bench_estimate(const double *d, int repeats, int monitored)
{
    const size_t n = (size_t)d[0];
    const int N = (int)d[1], with_cov = (int)d[2];
    const double *s = d + 3, *counts = d + 3 + 15 * N;
    osp_sensor sensors[OSP_MAX_SENSORS];
    static osp_layout layout;
    static osp_monitor mon;
    osp_monitor_config cfg;
    long n_excluded = 0;
    osp_estimator est;
    double best = 1e300, check = 0.0;
    int i, r;
    memset(sensors, 0, sizeof sensors); /* fields the file does not give (rounding, calibration_cov): zero */
    for (i = 0; i < N; i++, s += 15) {
        memcpy(sensors[i].position_mm, s, 3 * sizeof(double));
        memcpy(sensors[i].x_axis, s + 3, 3 * sizeof(double));
        memcpy(sensors[i].y_axis, s + 6, 3 * sizeof(double));
        sensors[i].counts_per_mm = s[9];
        sensors[i].noise_mm = s[10];
        sensors[i].misalignment_deg = s[11];
        sensors[i].scale[0] = s[12];
        sensors[i].scale[1] = s[13];
    }
    {
        /* Outputs allocated once and touched by an untimed warm-up run: the timed runs are
         * pure computation (the Python API, in contrast, pays for fresh output arrays). */
        double *quat = malloc(n * 4 * sizeof(double)), *euler = malloc(n * 3 * sizeof(double));
        double *phi = malloc(n * 3 * sizeof(double)), *cov = with_cov ? malloc(n * 9 * sizeof(double)) : NULL;
        double *sig = with_cov ? malloc(n * 3 * sizeof(double)) : NULL;
        int64_t *used = malloc(n * sizeof(int64_t)), *flags = malloc(n * sizeof(int64_t));
        double *chi2 = malloc(n * sizeof(double));
        int64_t *dof = malloc(n * sizeof(int64_t)), *excl = malloc(n * sizeof(int64_t));
        size_t k;
        if (osp_monitor_config_init(&cfg, 1e-4, 1e-3) != OSP_OK) return 2;
        for (r = -1; r < repeats; r++) {
            const double t0 = now_s();
            double dt;
            if (osp_layout_init(&layout, N, sensors) != OSP_OK) return 2;
            osp_estimator_init(&est, &layout, with_cov);
            if (monitored) {
                if (osp_monitor_init(&mon, &layout, &cfg) != OSP_OK) return 2;
                osp_run_monitored(&est, &mon, n, counts, NULL, quat, euler, phi, cov, sig, used, flags, chi2, dof, excl);
            } else {
                osp_run(&est, n, counts, quat, euler, phi, cov, sig, used, flags);
            }
            dt = now_s() - t0;
            if (r >= 0 && dt < best) best = dt;
        }
        check = quat[4 * (n - 1)] + euler[3 * (n - 1)];
        if (monitored)
            for (k = 0; k < n; k++) n_excluded += excl[k] != 0;
        free(chi2), free(dof), free(excl);
        free(quat), free(euler), free(phi), free(cov), free(sig), free(used), free(flags);
    }
    printf("samples_per_s %.6e\nchecksum %.17g\nrows_excluded %ld\n", (double)n / best, check, n_excluded);
    return 0;
}

static int bench_rls(const double *d, int repeats)
{
    const size_t n = (size_t)d[0];
    const int p = (int)d[1];
    const double lam = d[2], *x0 = d + 3, *P0 = x0 + p, *A = P0 + p * p, *y = A + n * 2 * (size_t)p, *w = y + 2 * n;
    double best = 1e300, x[OSP_RLS_MAX_PARAMS], P[OSP_RLS_MAX_PARAMS * OSP_RLS_MAX_PARAMS];
    int r;
    for (r = -1; r < repeats; r++) { /* r = -1: warm-up */
        double t0, dt;
        memcpy(x, x0, (size_t)p * sizeof(double));
        memcpy(P, P0, (size_t)(p * p) * sizeof(double));
        t0 = now_s();
        if (osp_rls_run(p, x, P, n, A, y, w, lam, NULL, NULL) != OSP_OK) return 3;
        dt = now_s() - t0;
        if (r >= 0 && dt < best) best = dt;
    }
    printf("samples_per_s %.6e\nchecksum %.17g\n", (double)n / best, x[0]);
    return 0;
}

int main(int argc, char **argv)
{
    size_t count;
    double *d;
    int st;
    if (argc != 4) {
        fprintf(stderr, "usage: bench_core estimate|monitored|rls FILE REPEATS\n");
        return 2;
    }
    d = read_all(argv[2], &count);
    st = strcmp(argv[1], "rls") == 0 ? bench_rls(d, atoi(argv[3]))
                                     : bench_estimate(d, atoi(argv[3]), strcmp(argv[1], "monitored") == 0);
    free(d);
    return st;
}
