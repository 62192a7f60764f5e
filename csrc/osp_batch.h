/**
 * @file osp_batch.h
 * @brief Blocked batch estimation: the pieces a caller runs on several cores.
 *
 * The library itself stays single-threaded C99 with no globals and no heap; these functions
 * split the work of osp_run() / osp_run_monitored() into steps over row ranges that a
 * caller with threads (the Python binding, src/optosphere/_core.c) runs in parallel:
 *
 *  1. osp_block_local() for every block of rows, in parallel: the increments, the monitor's
 *     decisions and the block's own attitude chain and covariance, started from the identity
 *     (the chain is a product, q_r = L_r (x) q_start with L_r the block's own product).
 *     A block other than the first starts its monitor from osp_block_prime() (the window of
 *     the rows before it, nothing excluded, no suspension): a speculation, right whenever
 *     the monitor is in that state at the end of the block before, which the caller checks in order
 *     (osp_block_clean()) and otherwise runs the block again from the true monitor.
 *  2. osp_block_carry(), in order: the state at each block's start from the block before
 *     (q_start' = L_end (x) q_start, P_start' = R(L_end) P_start R(L_end)^T + S_end).
 *  3. osp_block_fixup() for every block, in parallel: the rows' attitude, covariance,
 *     Euler angles and 1-sigma from the block's start state.
 *
 * The rows' increments, monitor decisions, flags and sensor counts are those of osp_run()
 * bit for bit; the attitude and covariance differ from the one-chain result by rounding
 * only (~1e-16 per row of the chain, measured ~1e-13 over millions of rows). The block
 * boundaries, not the number of threads, decide the rounding: fixed boundaries give the
 * same bits for any number of threads.
 */
#ifndef OSP_BATCH_H
#define OSP_BATCH_H

#include "optosphere.h"
#include "osp_monitor.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * The block's own pass over n rows: the estimator must start at the identity with zero
 * covariance and no gap (osp_estimator_reset(est, NULL, NULL)); its Euler output is
 * switched off here (the fix-up computes it). mon: the monitor at the block's start, or
 * NULL for no monitoring.
 *
 * @param lquat  n * 4: the block's chain L_r after each row (the estimator's state)
 * @param lcov   n * 9 or NULL: the block's covariance S_r after each row (with_cov)
 * Other outputs as osp_run_monitored() (each may be NULL; chi2, chi2_dof, excluded are
 * not written without a monitor). flags lack OSP_FLAG_AFTER_GAP for gaps before the block.
 * @return number of unsolved rows
 */
size_t osp_block_local(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                       double *lquat, double *phi_rad, double *lcov, int64_t *n_used, int64_t *flags, double *chi2,
                       int64_t *chi2_dof, int64_t *excluded);

/**
 * A monitor for a block that starts after the rows `counts` (n_before rows, normally the
 * cfg.window rows just before the block): reset, those rows fed through it, then
 * everything it excluded forgotten. Its window is then what the monitor run over the whole
 * log has at the block's start (exactly, for whole-number counts); its exclusions and
 * suspension score are the speculation "nothing excluded, score 0".
 */
void osp_block_prime(osp_monitor *mon, size_t n_before, const double *counts, const double *squal);

/** 1 if the monitor has nothing excluded, a zero suspension score and no suspension: a
 *  block starting from this state gives what the speculative start of osp_block_prime()
 *  gave (the monitor's other state is its window, which the priming reproduces). */
int osp_block_clean(const osp_monitor *mon);

/**
 * The state after a block from the state before it and the block's chain and covariance
 * at its last row: q <- L_end (x) q (renormalised), P <- R(L_end) P R(L_end)^T + S_end
 * (P, S_end may be NULL without covariance).
 */
void osp_block_carry(const double lquat_end[4], const double *lcov_end, double q[4], double *P);

/**
 * The rows' outputs from the block's start state q0 (4), P0 (9 or NULL): in place, lquat
 * becomes the attitude quat (w >= 0, NaN where unsolved) and lcov the covariance; Euler
 * angles (if euler_deg) and 1-sigma (if sigma_euler_deg, needs lcov) as osp_run().
 * gap_before: a row before the block was unsolved (sets OSP_FLAG_AFTER_GAP in flags).
 */
void osp_block_fixup(size_t n, const double q0[4], const double *P0, int gap_before, double *lquat, double *lcov,
                     double *euler_deg, double *sigma_euler_deg, int64_t *flags);

#ifdef __cplusplus
}
#endif

#endif /* OSP_BATCH_H */
