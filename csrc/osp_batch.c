/*
 * Blocked batch estimation: see osp_batch.h. Single-threaded C99 like the rest of the
 * library; the threads are the caller's (src/optosphere/_core.c).
 */
#include "osp_batch.h"
#include "osp_internal.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

size_t osp_block_local(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                       const unsigned char *restart, double *lquat, double *phi_rad, double *lcov, int64_t *n_used,
                       int64_t *flags, double *chi2, int64_t *chi2_dof, int64_t *excluded, size_t *n_out)
{
    const size_t N = (size_t)est->layout->n_sensors, stride = 2 * N;
    size_t r, w = 0, unsolved = 0;
    osp_sample o;
    osp_decision d;
    osp_increment inc;
    est->with_euler = 0; /* osp_block_outputs computes the angles from the chain */
    if (est->decimate <= 1 && est->record == NULL) {
        /* One output row per input row: osp_update_monitored's / osp_update's arithmetic
         * (osp_run_monitored's loop) with the increments written straight into the arrays,
         * no osp_sample in between and no row outputs (the chain and osp_block_outputs make
         * them). */
        const uint32_t full = est->layout->full_mask;
        double dq_s[4], q_s[9], p_s[3], chi2_s;
        int64_t i_s[4];
        osp_solution sol;
        /* Absent outputs go to scratch (stride 0): no test per row. */
        double *dq = lquat != NULL ? lquat : dq_s, *q = lcov != NULL && est->with_cov ? lcov : q_s;
        double *p = phi_rad != NULL ? phi_rad : p_s, *x2 = chi2 != NULL ? chi2 : &chi2_s;
        int64_t *nu = n_used != NULL ? n_used : &i_s[0], *fl = flags != NULL ? flags : &i_s[1];
        int64_t *dof = chi2_dof != NULL ? chi2_dof : &i_s[2], *ex = excluded != NULL ? excluded : &i_s[3];
        const size_t s_dq = lquat != NULL ? 4 : 0, s_q = q != q_s ? 9 : 0, s_p = phi_rad != NULL ? 3 : 0;
        const size_t s_x2 = chi2 != NULL, s_nu = n_used != NULL, s_fl = flags != NULL, s_dof = chi2_dof != NULL,
                     s_ex = excluded != NULL;
        const double *c = counts;
        for (r = 0; r < n; r++, c += stride, dq += s_dq, q += s_q, p += s_p, nu += s_nu, fl += s_fl) {
            uint32_t used;
            unsigned f;
            if (restart != NULL && restart[r]) osp_estimator_restart_coning(est);
            if (mon != NULL) {
                osp_internal_monitor_step(mon, c, squal ? squal + r * N : NULL, &d, &sol);
                used = d.used;
                f = osp_internal_record_step(est, c, used, &sol, dq, q, p);
                /* A sample whose residual test still fails is no neighbour for the coning
                 * correction (as osp_update_monitored). */
                if (d.flags & OSP_FLAG_UNRESOLVED) osp_estimator_restart_coning(est);
                f |= d.flags;
                *x2 = d.chi2;
                *dof = d.dof;
                *ex = (int64_t)d.excluded;
                x2 += s_x2;
                dof += s_dof;
                ex += s_ex;
            } else {
                used = osp_internal_reading_mask(est->layout, c);
                f = osp_internal_record_step(est, c, used, NULL, dq, q, p);
            }
            *nu = osp_popcount32(used & full);
            *fl = (int64_t)f;
            unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
        }
        if (n_out) *n_out = n;
        return unsolved;
    }
    est->record = &inc;  /* the increments, not the chain: osp_block_chain chains them */
    for (r = 0; r < n; r++) {
        const double *c = counts + r * stride;
        unsigned f;
        if (restart != NULL && restart[r]) osp_estimator_restart_coning(est);
        f = mon != NULL ? osp_update_monitored(est, mon, c, squal ? squal + r * N : NULL, &o, &d) : osp_update(est, c, &o);
        if (f & OSP_FLAG_PENDING) continue; /* decimating: the output interval goes on */
        if (inc.applied)
            memcpy(lquat + 4 * w, inc.dq, sizeof inc.dq);
        else
            memset(lquat + 4 * w, 0, 4 * sizeof(double)); /* not a rotation: the chain stays */
        if (lcov != NULL && est->with_cov) memcpy(lcov + 9 * w, inc.q_rad2, sizeof inc.q_rad2);
        if (phi_rad) memcpy(phi_rad + 3 * w, o.phi_rad, sizeof o.phi_rad);
        if (n_used) n_used[w] = o.n_used;
        if (flags) flags[w] = (int64_t)f;
        if (mon != NULL) {
            if (chi2) chi2[w] = d.chi2;
            if (chi2_dof) chi2_dof[w] = d.dof;
            if (excluded) excluded[w] = (int64_t)d.excluded;
        }
        unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
        w++;
    }
    est->record = NULL;
    if (n_out) *n_out = w;
    return unsolved;
}

void osp_block_copy_monitor(osp_monitor *to, const osp_monitor *from, int fresh)
{
    const size_t W = (size_t)from->cfg.window, n2 = 2 * (size_t)from->layout->n_sensors;
    const uint64_t clock = fresh ? 0 : to->clock;
    memcpy(to, from, offsetof(osp_monitor, ring));
    if (W > 0) {
        memcpy(to->ring, from->ring, (W + 1) * n2 * sizeof to->ring[0]);
        memcpy(to->row_root, from->row_root, (W + 1) * sizeof to->row_root[0]);
    }
    /* From the window bound up to the cache: the bound's state and the two full patterns. */
    memcpy((char *)to + offsetof(osp_monitor, win_bound), (const char *)from + offsetof(osp_monitor, win_bound),
           offsetof(osp_monitor, clock) - offsetof(osp_monitor, win_bound));
    if (fresh) {
        memset(to->cache_stamp, 0, sizeof to->cache_stamp); /* empty: no slot's pattern is read */
        to->last_slot[0] = to->last_slot[1] = 0;
    }
    /* The cache's replacement clock must not go back below its own stamps. */
    to->clock = clock > from->clock ? clock : from->clock;
}

/* The speculation "nothing excluded, no suspension score". hold and good only matter for
 * excluded sensors (an exclusion sets both), so clearing them is the clean state. */
static void make_clean(osp_monitor *mon)
{
    int i;
    mon->excluded = 0;
    mon->score = 0;
    mon->suspended = 0;
    for (i = 0; i < OSP_MAX_SENSORS; i++) mon->hold[i] = mon->good[i] = 0;
}

void osp_block_take_history(osp_estimator *to, const osp_estimator *from)
{
    to->n_history = from->n_history;
    memcpy(to->history_rad, from->history_rad, sizeof to->history_rad);
    to->n_sub = from->n_sub;
    to->n_sub_used = from->n_sub_used;
    memcpy(to->fold_quat, from->fold_quat, sizeof to->fold_quat);
    memcpy(to->fold_cov_rad2, from->fold_cov_rad2, sizeof to->fold_cov_rad2);
    to->fold_flags = from->fold_flags;
    to->fold_valid = from->fold_valid;
    /* The previous row's pattern, for the rounding errors it shares with the next. */
    to->prev_solved = from->prev_solved;
    to->prev_mask = from->prev_mask;
    memcpy(to->memo, from->memo, sizeof to->memo);
    to->memo_last = from->memo_last;
}

void osp_block_start(osp_estimator *est, osp_monitor *mon, size_t n_before, const double *counts,
                     const double *squal, const unsigned char *restart)
{
    const size_t N = (size_t)est->layout->n_sensors, stride = 2 * N;
    /* The coning history needs the last OSP_CONING_ORDER increments; the rounding cross term
     * the last row's pattern. */
    const size_t H = n_before < OSP_CONING_ORDER ? n_before : OSP_CONING_ORDER;
    osp_decision d;
    osp_estimator hist;
    size_t r;
    if (mon != NULL) {
        osp_monitor_reset(mon);
        for (r = 0; r + H < n_before; r++) osp_monitor_step(mon, counts + r * stride, squal ? squal + r * N : NULL, &d);
        make_clean(mon);
    }
    osp_estimator_reset(est, NULL, NULL);
    est->with_euler = 0;
    for (r = n_before - H; r < n_before; r++) {
        const double *c = counts + r * stride;
        if (restart != NULL && restart[r]) osp_estimator_restart_coning(est);
        if (mon != NULL)
            osp_update_monitored(est, mon, c, squal ? squal + r * N : NULL, NULL, NULL);
        else
            osp_update(est, c, NULL);
    }
    if (mon != NULL) make_clean(mon);
    /* The chain back to the start, the history kept; the block starts an output interval. */
    hist = *est;
    osp_estimator_reset(est, NULL, NULL);
    /* The block starts at an output interval's start: the history and the last row's
     * pattern, no pending samples. */
    est->n_history = hist.n_history;
    memcpy(est->history_rad, hist.history_rad, sizeof est->history_rad);
    est->prev_solved = hist.prev_solved;
    est->prev_mask = hist.prev_mask;
    memcpy(est->memo, hist.memo, sizeof est->memo);
    est->memo_last = hist.memo_last;
}

int osp_block_same_history(const osp_estimator *a, const osp_estimator *b)
{
    if (a->n_history != b->n_history ||
        memcmp(a->history_rad, b->history_rad, (size_t)a->n_history * sizeof a->history_rad[0]) != 0)
        return 0;
    if (a->with_cov && a->layout->any_rounding && !(a->decimate > 1)) /* the cross term's previous row */
        return a->prev_solved == b->prev_solved && (!a->prev_solved || a->prev_mask == b->prev_mask);
    return 1;
}

int osp_block_clean(const osp_monitor *mon)
{
    return mon->excluded == 0 && mon->score == 0 && !mon->suspended;
}

void osp_block_chain(size_t n, double q[4], double *P, double *lquat, double *lcov)
{
    size_t r;
    for (r = 0; r < n; r++) {
        double *dq = lquat + 4 * r;
        if (dq[0] != 0.0 || dq[1] != 0.0 || dq[2] != 0.0 || dq[3] != 0.0) {
            /* step()'s arithmetic, operation for operation: the same bits as the sequential loop. */
            if (P != NULL) osp_cov_step_quat(dq, (double(*)[3])P, (const double(*)[3])(lcov + 9 * r));
            osp_chain_step(dq, q);
        }
        memcpy(dq, q, 4 * sizeof(double));
        if (P != NULL) memcpy(lcov + 9 * r, P, 9 * sizeof(double));
    }
}

void osp_block_outputs(size_t n, int gap_before, double *lquat, double *lcov, double *euler_deg,
                       double *sigma_euler_deg, int64_t *flags)
{
    size_t r;
    double e_s[3];
    static const double no_cov[3][3] = {{0.0, 0.0, 0.0}, {0.0, 0.0, 0.0}, {0.0, 0.0, 0.0}};
    for (r = 0; r < n; r++) {
        double q[4];
        const int unsolved = (flags[r] & OSP_FLAG_UNSOLVED) != 0;
        memcpy(q, lquat + 4 * r, sizeof q); /* the outputs overwrite the state in place */
        if (gap_before) flags[r] |= OSP_FLAG_AFTER_GAP;
        /* The covariance read in place: no output is written over it (cov is not asked for). */
        osp_attitude_outputs(q, lcov != NULL ? (const double(*)[3])(lcov + 9 * r) : no_cov, unsolved, euler_deg != NULL,
                             lquat + 4 * r,
                             euler_deg ? euler_deg + 3 * r : e_s, NULL,
                             lcov ? sigma_euler_deg ? sigma_euler_deg + 3 * r : NULL : NULL);
    }
}
