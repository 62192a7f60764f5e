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

/* Inverse of a symmetric positive definite 3x3 given as its upper triangle {xx, xy, xz, yy,
 * yz, zz}, by LDL^T on a / scale (scale > 0, e.g. its largest eigenvalue); returns 0 if not
 * positive definite. (optosphere.c) */
int osp_internal_sym3_inverse(const double a[6], double scale, double inv[3][3]);

#endif
