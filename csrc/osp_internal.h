/*
 * Helpers shared by the core's translation units (optosphere.c, osp_monitor.c); not part of
 * the public API.
 */
#ifndef OSP_INTERNAL_H
#define OSP_INTERNAL_H

#include <stdint.h>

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
