/*
 * The C tests' harness: CHECK counts and reports without stopping, so one run shows every
 * failure; a deterministic generator so runs repeat; the paper's octant layout.  Included
 * by each tests/c/test_*.c (each a program of its own), hence static definitions.
 */
#ifndef OSP_TEST_CHECK_H
#define OSP_TEST_CHECK_H

#include <math.h>
#include <stdio.h>
#include <string.h>

static int failures = 0, checks = 0;

#define CHECK(cond)                                                            \
    do {                                                                       \
        checks++;                                                              \
        if (!(cond)) {                                                         \
            failures++;                                                        \
            fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
        }                                                                      \
    } while (0)

#define CHECK_CLOSE(a, b, tol)                                                 \
    do {                                                                       \
        double a_ = (a), b_ = (b);                                             \
        checks++;                                                              \
        if (!(fabs(a_ - b_) <= (tol))) {                                       \
            failures++;                                                        \
            fprintf(stderr, "%s:%d: %s = %.17g, expected %s = %.17g (tol %g)\n", __FILE__, __LINE__, #a, a_, #b, \
                    b_, (double)(tol));                                        \
        }                                                                      \
    } while (0)

#define PI 3.14159265358979323846

/* A small deterministic generator (xorshift64*), uniform in [-1, 1). */
static unsigned long long rng_state = 88172645463325252ULL;
static double urand(void)
{
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (double)((rng_state * 2685821657736338717ULL) >> 11) / 4503599627370496.0 - 1.0;
}

/* Needs optosphere.h (osp_sensor), included before this file. */
/* The paper's octant layout with docs/conventions.md §2's axes: z = -r/|r|, y = e_z x r / |.|, x = y x z. */
static void octant(osp_sensor s[8], double radius_mm)
{
    static const double sg[8][3] = {{1, 1, 1},  {-1, 1, 1},  {-1, -1, 1}, {1, -1, 1},
                                    {1, 1, -1}, {-1, 1, -1}, {-1, -1, -1}, {1, -1, -1}};
    int i, k;
    for (i = 0; i < 8; i++) {
        double r[3], u[3], y[3], n;
        for (k = 0; k < 3; k++) r[k] = sg[i][k] * radius_mm / sqrt(3.0);
        n = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
        for (k = 0; k < 3; k++) u[k] = -r[k] / n;
        y[0] = -r[1]; /* e_z x r */
        y[1] = r[0];
        y[2] = 0;
        n = sqrt(y[0] * y[0] + y[1] * y[1]);
        y[0] /= n;
        y[1] /= n;
        memcpy(s[i].position_mm, r, sizeof r);
        memcpy(s[i].y_axis, y, sizeof y);
        s[i].x_axis[0] = y[1] * u[2] - y[2] * u[1];
        s[i].x_axis[1] = y[2] * u[0] - y[0] * u[2];
        s[i].x_axis[2] = y[0] * u[1] - y[1] * u[0];
        s[i].counts_per_mm = 10000.0 / 25.4;
        s[i].noise_mm = 0.0009;
        s[i].misalignment_deg = 0.0;
        s[i].scale[0] = s[i].scale[1] = 1.0;
        s[i].rounding = 0;
        memset(s[i].calibration_cov, 0, sizeof s[i].calibration_cov);
    }
}

#endif
