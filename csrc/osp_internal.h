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
    /* SWAR: a dozen operations whatever the mask (not one loop turn per set bit). */
    m = m - ((m >> 1) & 0x55555555u);
    m = (m & 0x33333333u) + ((m >> 2) & 0x33333333u);
    return (int)((((m + (m >> 4)) & 0x0F0F0F0Fu) * 0x01010101u) >> 24);
}

/* P = (B^T W B)^-1 of the sensors in mask (cov_rad2 may be NULL: the test only); returns
 * whether the pattern is solved, by the same test as osp_layout_gain. */
struct osp_layout;
int osp_layout_cov(const struct osp_layout *lay, uint32_t mask, double cov_rad2[3][3]);

/* phi = L c of the full pattern in fixed point (OSP_SP_FPU builds): returns 0, phi
 * untouched, unless every count is a whole number of magnitude below 2^20. */
int osp_solve_full_fixed(const struct osp_layout *lay, const double counts[], double phi_rad[3]);

/* B^T W c over the sensors in mask, in fixed point (OSP_SP_FPU builds); the same
 * conditions as osp_solve_full_fixed, with the pattern's own limit of sum |counts|. */
int osp_btwc_fixed(const struct osp_layout *lay, const double counts[], uint32_t mask, int64_t max_sum,
                   double btwc[3]);

/* Largest sum of |counts| for which 2^-31 * max_abs_entry * sum <= OSP_FIXED_MAX_ERROR_RAD. */
int64_t osp_fixed_max_sum(double max_abs_entry);

/* The increment of a row solved elsewhere (by the monitor, whose row test solves it
 * anyway): the estimator then only chains it. cov_rad2 is the pattern's P. */
struct osp_estimator;
struct osp_sample;
typedef struct osp_solution {
    int solved;
    double phi_rad[3];
    const double (*cov_rad2)[3];
} osp_solution;

/* osp_update_masked with the row's increment given (sol != NULL) or solved here (NULL). */
unsigned osp_update_solved(struct osp_estimator *est, const double counts[], uint32_t mask, const osp_solution *sol,
                           struct osp_sample *out);

/* The estimator's step of one row without decimation (est->decimate == 1: it never returns
 * OSP_FLAG_PENDING), its outputs written straight into the caller's arrays (a batch loop's
 * rows): as osp_update_solved, which goes through an osp_sample. quat, euler_deg (written
 * if want_euler or sigma) and phi_rad are required; cov and sigma may be NULL. */
unsigned osp_internal_step(struct osp_estimator *est, const double counts[], uint32_t mask, const osp_solution *sol,
                           int want_euler, double quat[4], double euler_deg[3], double phi_rad[3], double *cov,
                           double *sigma);

/* The estimator's step of one row without decimation for the blocked batch's own pass
 * (osp_batch.c): the increment's quaternion into dq (zeros where not applied: the chain stays)
 * and, with the covariance, its term Q_n into q_rad2 (9, row-major; may be NULL; untouched
 * where not applied), phi_rad as osp_internal_step; neither the attitude nor the covariance
 * is stepped and no row outputs are made (the chain and osp_block_outputs do that). The
 * arithmetic of osp_estimator.record's: the same bits. */
unsigned osp_internal_record_step(struct osp_estimator *est, const double counts[], uint32_t mask,
                                  const osp_solution *sol, double dq[4], double *q_rad2, double phi_rad[3]);

/* The sensors with a reading in a row (as osp_update: both counts finite and in range). */
uint32_t osp_internal_reading_mask(const struct osp_layout *lay, const double counts[]);

/* osp_monitor_step that also hands the row's solved increment (of dec->used) to the caller's
 * estimator step (osp_monitor.c; osp_run_monitored's and the blocked batch's loops). */
struct osp_monitor;
struct osp_decision;
unsigned osp_internal_monitor_step(struct osp_monitor *mon, const double counts[], const double squal[],
                                   struct osp_decision *dec, osp_solution *sol);

/* Inverse of a symmetric positive definite 3x3 given as its upper triangle {xx, xy, xz, yy,
 * yz, zz}, by LDL^T on a / scale (scale > 0, e.g. its largest eigenvalue); returns 0 if not
 * positive definite. (optosphere.c) */
int osp_internal_sym3_inverse(const double a[6], double scale, double inv[3][3]);
/* The outputs of a row from the chain's state (optosphere.c; used by step() and osp_batch.c). */
void osp_attitude_outputs(const double state[4], const double P[3][3], int unsolved, int want_euler, double quat[4],
                          double euler_deg[3], double *cov, double *sigma);

/* q <- dq (x) q, renormalised: the chain's step (optosphere.c; step() and the blocked batch's
 * osp_block_chain run this one function, so both give the same bits). */
void osp_chain_step(const double dq[4], double quat[4]);
/* P <- R P R^T + Q (symmetric; the upper triangle's sums mirrored): the covariance's step, shared
 * the same way. */
void osp_cov_step(const double R[3][3], double P[3][3], const double Q[3][3]);
/* osp_cov_step with R = R(dq) (osp_quat_to_matrix): the same arithmetic, so the same bits as the
 * two calls; the blocked batch's in-order pass (osp_block_chain). */
void osp_cov_step_quat(const double dq[4], double P[3][3], const double Q[3][3]);

#endif
