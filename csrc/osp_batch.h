/**
 * @file osp_batch.h
 * @brief Blocked batch estimation: the pieces a caller runs on several cores.
 *
 * The library itself stays single-threaded C99 with no globals and no heap; these functions
 * split the work of osp_run() / osp_run_monitored() into steps over row ranges that a
 * caller with threads (the Python binding, src/optosphere/_core.c) runs in parallel:
 *
 *  1. osp_block_local() for every block of rows, in parallel: the increments (their
 *     quaternions and covariance terms, as osp_estimator.record has them; written straight
 *     into the arrays, no row outputs made) and the monitor's decisions.
 *     A block other than the first starts from osp_block_start(): its monitor the window of
 *     the rows before it, nothing excluded, no suspension; its coning history the increments
 *     of the rows just before it (recomputed: each is the least squares of its own row). A
 *     speculation, right whenever the monitor is in that state at the end of the block
 *     before and the history is that block's, which the caller checks in order
 *     (osp_block_clean(), osp_block_same_history()) and otherwise runs the block again from
 *     the true state. With decimation the blocks start at output interval boundaries.
 *  2. osp_block_chain(), in order: the attitude chain and covariance row by row from the
 *     increments (the sequential loop's own arithmetic: its bits).
 *  3. osp_block_outputs() for every block, in parallel: the rows' attitude, Euler angles
 *     and 1-sigma from the chain's states.
 *
 * Every output is that of osp_run() / osp_run_monitored() bit for bit: the increments
 * (coning-corrected under OSP_MOTION_CONTINUOUS), monitor decisions, flags, sensor counts,
 * the attitude, Euler angles, the covariance and 1-sigma, for any number of threads and any
 * block boundaries.
 */
#ifndef OSP_BATCH_H
#define OSP_BATCH_H

#include "optosphere.h"
#include "osp_monitor.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * The block's own pass over n input rows: the estimator must have no gap
 * (osp_block_start(), or osp_estimator_reset(est, NULL, NULL)), and the coning history and
 * any pending output interval of the rows before the block (its chain is not used);
 * its Euler output is switched off here (the fix-up computes it). mon: the monitor at the
 * block's start, or NULL for no monitoring. restart: n flags or NULL, nonzero: the coning
 * history is forgotten before that row (osp_estimator_restart_coning).
 *
 * Outputs have one row per completed output interval (every row without decimation; see
 * osp_run()), *n_out of them:
 * @param lquat  n_out * 4: each output row's increment quaternion dq (zeros: not applied)
 * @param lcov   n_out * 9 or NULL: its covariance term (with_cov; osp_increment.q_rad2)
 * Other outputs as osp_run_monitored() (each may be NULL; chi2, chi2_dof, excluded are
 * not written without a monitor). flags lack OSP_FLAG_AFTER_GAP for gaps before the block.
 * @return number of unsolved output rows
 */
size_t osp_block_local(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                       const unsigned char *restart, double *lquat, double *phi_rad, double *lcov, int64_t *n_used,
                       int64_t *flags, double *chi2, int64_t *chi2_dof, int64_t *excluded, size_t *n_out);

/**
 * The speculative start of a block after the rows `counts` (n_before of them, normally the
 * cfg.window rows just before the block, at least OSP_CONING_ORDER): the estimator `est`
 * (its layout, covariance switch and motion set, any state) and the monitor `mon` (NULL
 * without monitoring) as the sequential run has them at the block's start whenever the
 * monitor there has nothing excluded and a zero suspension score (osp_block_clean()).
 *
 * The monitor is reset and those rows fed through it (the last OSP_CONING_ORDER of them
 * with the estimator too, so that its coning history holds their increments, solved from
 * the sensors the monitor kept), with everything it excluded forgotten before those last
 * rows and again at the end. Its window is then what the monitor run over the whole log has
 * at the block's start (exactly, for whole-number counts). The estimator is then at the
 * identity, zero covariance, no gap and no pending output interval (the block starts one),
 * with that coning history. restart: n_before flags or NULL (as osp_block_local()).
 */
void osp_block_start(osp_estimator *est, osp_monitor *mon, size_t n_before, const double *counts,
                     const double *squal, const unsigned char *restart);

/**
 * The monitor `to` becomes `from` (settings and state, the same decisions from here on)
 * without copying the pattern cache: its patterns are functions of the layout and settings
 * only, so `to` keeps its own if it is a monitor of the same layout and settings (fresh 0),
 * else (fresh nonzero: any memory, e.g. fresh from malloc) it starts with an empty one.
 * Copies the window ring's slots in use only: a few KB instead of the struct's ~260 KB of
 * the Python build, for every block's start.
 */
void osp_block_copy_monitor(osp_monitor *to, const osp_monitor *from, int fresh);

/** 1 if the coning histories of a and b are the same (the same number of previous increments,
 *  the same bits): a block started with one gives what it gives started with the other. */
int osp_block_same_history(const osp_estimator *a, const osp_estimator *b);

/** The estimator `to` takes the coning history and the pending output interval of `from`
 *  (the rest of its state, the chain included, is kept). */
void osp_block_take_history(osp_estimator *to, const osp_estimator *from);

/** 1 if the monitor has nothing excluded, a zero suspension score and no suspension: a
 *  block starting from this state gives what the speculative start of osp_block_start()
 *  gave (the monitor's other state is its window, which the priming reproduces). */
int osp_block_clean(const osp_monitor *mon);

/**
 * The chain over a block's n output rows, in order (the one pass that is not parallel: a few
 * dozen operations per row): from the state q (4), P (9, or NULL without covariance) before
 * the block, lquat (the increments dq of osp_block_local, zero where the chain does not move)
 * becomes the chain's state after each row and lcov (the increments' covariance terms) its
 * covariance; q and P end as the state after the block. The arithmetic of the sequential
 * step (P_C,n = R P_C,n-1 R^T + Q_n), so the attitude and covariance are the sequential
 * loop's bit for bit.
 */
void osp_block_chain(size_t n, double q[4], double *P, double *lquat, double *lcov);

/**
 * The rows' outputs from the chain's states, in place (in parallel, any rows): lquat becomes
 * the attitude quat (w >= 0, NaN where unsolved); Euler angles (if euler_deg) and 1-sigma
 * (if sigma_euler_deg, needs lcov) as osp_run(). gap_before: a row before these was unsolved
 * (sets OSP_FLAG_AFTER_GAP in flags).
 */
void osp_block_outputs(size_t n, int gap_before, double *lquat, double *lcov, double *euler_deg,
                       double *sigma_euler_deg, int64_t *flags);

#ifdef __cplusplus
}
#endif

#endif /* OSP_BATCH_H */
