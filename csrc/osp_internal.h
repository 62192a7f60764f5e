/*
 * Helpers shared by the core's translation units (optosphere.c, osp_monitor.c); not part of
 * the public API.
 */
#ifndef OSP_INTERNAL_H
#define OSP_INTERNAL_H

#include <math.h>
#include <stdint.h>

/* C99's INFINITY and NAN are float constants: as doubles, so that no expression mixes
 * float into double (-Wdouble-promotion, the usual warning of Cortex-M4F firmware, where
 * a double is emulated in software). */
#define OSP_INF ((double)INFINITY)
#define OSP_NAN ((double)NAN)

/* Sensors in a pattern mask. */
static inline int osp_popcount32(uint32_t m)
{
    int n = 0;
    while (m) {
        m &= m - 1u;
        n++;
    }
    return n;
}

#endif
