/*
 * The C tests' harness: CHECK counts and reports without stopping, so one run shows every
 * failure; a deterministic generator so runs repeat.  Included by each tests/c/test_*.c
 * (each a program of its own), hence static definitions.
 */
#ifndef OSP_TEST_CHECK_H
#define OSP_TEST_CHECK_H

#include <math.h>
#include <stdio.h>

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

#endif
