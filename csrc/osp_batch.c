/*
 * Blocked batch estimation: see osp_batch.h. Single-threaded C99 like the rest of the
 * library; the threads are the caller's (src/optosphere/_core.c).
 */
#include "osp_batch.h"
#include "osp_internal.h"

#include <math.h>
#include <string.h>

size_t osp_block_local(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                       double *lquat, double *phi_rad, double *lcov, int64_t *n_used, int64_t *flags, double *chi2,
                       int64_t *chi2_dof, int64_t *excluded)
{
    const size_t N = (size_t)est->layout->n_sensors, stride = 2 * N;
    size_t r, unsolved = 0;
    osp_sample o;
    osp_decision d;
    est->with_euler = 0; /* the fix-up computes the angles from the whole chain */
    for (r = 0; r < n; r++) {
        const double *c = counts + r * stride;
        const unsigned f = mon != NULL ? osp_update_monitored(est, mon, c, squal ? squal + r * N : NULL, &o, &d)
                                       : osp_update(est, c, &o);
        memcpy(lquat + 4 * r, est->quat, sizeof est->quat);
        if (lcov != NULL && est->with_cov) memcpy(lcov + 9 * r, est->cov_c_rad2, sizeof est->cov_c_rad2);
        if (phi_rad) memcpy(phi_rad + 3 * r, o.phi_rad, sizeof o.phi_rad);
        if (n_used) n_used[r] = o.n_used;
        if (flags) flags[r] = (int64_t)f;
        if (mon != NULL) {
            if (chi2) chi2[r] = d.chi2;
            if (chi2_dof) chi2_dof[r] = d.dof;
            if (excluded) excluded[r] = (int64_t)d.excluded;
        }
        unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
    }
    return unsolved;
}

void osp_block_prime(osp_monitor *mon, size_t n_before, const double *counts, const double *squal)
{
    const size_t N = (size_t)mon->layout->n_sensors, stride = 2 * N;
    osp_decision d;
    size_t r;
    int i;
    osp_monitor_reset(mon);
    for (r = 0; r < n_before; r++) osp_monitor_step(mon, counts + r * stride, squal ? squal + r * N : NULL, &d);
    /* The speculation: nothing excluded, no suspension score. hold and good only matter for
     * excluded sensors (an exclusion sets both), so clearing them is the clean state. */
    mon->excluded = 0;
    mon->score = 0;
    mon->suspended = 0;
    for (i = 0; i < OSP_MAX_SENSORS; i++) mon->hold[i] = mon->good[i] = 0;
}

int osp_block_clean(const osp_monitor *mon)
{
    return mon->excluded == 0 && mon->score == 0 && !mon->suspended;
}

/* q_r = L_r (x) q0, renormalised (the chain's product, docs/conventions.md §1's order). */
static void chain(const double L[4], const double q0[4], double q[4])
{
    double n;
    int j;
    osp_quat_multiply(L, q0, q);
    n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    for (j = 0; j < 4; j++) q[j] /= n;
}

/* P = R(L) P0 R(L)^T + S (P0 NULL: P = S). */
static void propagate(const double L[4], const double *P0, const double *S, double P[3][3])
{
    double R[3][3], T[3][3];
    int j, k;
    if (P0 == NULL) {
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) P[j][k] = S[3 * j + k];
        return;
    }
    osp_quat_to_matrix(L, R);
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) T[j][k] = R[j][0] * P0[k] + R[j][1] * P0[3 + k] + R[j][2] * P0[6 + k];
    for (j = 0; j < 3; j++)
        for (k = j; k < 3; k++)
            P[j][k] = P[k][j] = T[j][0] * R[k][0] + T[j][1] * R[k][1] + T[j][2] * R[k][2] + S[3 * j + k];
}

void osp_block_carry(const double lquat_end[4], const double *lcov_end, double q[4], double *P)
{
    double q2[4], P2[3][3];
    chain(lquat_end, q, q2);
    memcpy(q, q2, sizeof q2);
    if (P != NULL && lcov_end != NULL) {
        propagate(lquat_end, P, lcov_end, P2);
        memcpy(P, P2, sizeof P2);
    }
}

void osp_block_fixup(size_t n, const double q0[4], const double *P0, int gap_before, double *lquat, double *lcov,
                     double *euler_deg, double *sigma_euler_deg, int64_t *flags)
{
    size_t r;
    double e_s[3];
    for (r = 0; r < n; r++) {
        double q[4], P[3][3];
        const int unsolved = (flags[r] & OSP_FLAG_UNSOLVED) != 0;
        chain(lquat + 4 * r, q0, q);
        if (lcov != NULL) propagate(lquat + 4 * r, P0, lcov + 9 * r, P);
        if (gap_before) flags[r] |= OSP_FLAG_AFTER_GAP;
        osp_attitude_outputs(q, (const double(*)[3])P, unsolved, euler_deg != NULL, lquat + 4 * r,
                             euler_deg ? euler_deg + 3 * r : e_s, lcov ? lcov + 9 * r : NULL,
                             lcov ? sigma_euler_deg ? sigma_euler_deg + 3 * r : NULL : NULL);
    }
}
