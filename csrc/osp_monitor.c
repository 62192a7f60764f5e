/*
 * optosphere integrity monitor: see osp_monitor.h for the contract. The NumPy reference
 * is src/optosphere/monitor.py (Monitor.step, which this file follows line by line);
 * tests/test_monitor_c.py checks that both make the same decisions.
 */
#include "osp_monitor.h"
#include "osp_internal.h"

#include <math.h>
#include <string.h>

#if OSP_MONITOR_CACHE < 2
#error "OSP_MONITOR_CACHE must be at least 2 (a row holds its row and window patterns)"
#endif

/* numpy.linalg.pinv(..., rcond=1e-9, hermitian=True) of the 2x2 C_j (as the reference). */
#define OSP_PINV_RCOND 1e-9

/* ------------------------------------------------------------------ chi-square quantile */

/* Regularised upper incomplete gamma Q(a, x) (Numerical Recipes' gser / gcf). */
static double gamma_q(double a, double x)
{
    const double eps = 1e-16, tiny = 1e-300;
    const double lead = -x + a * log(x) - lgamma(a);
    int n;
    if (x <= 0.0) return 1.0;
    if (x < a + 1.0) {
        double ap = a, del = 1.0 / a, sum = del;
        for (n = 0; n < 1000; n++) {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if (fabs(del) < fabs(sum) * eps) break;
        }
        return 1.0 - sum * exp(lead);
    } else {
        /* Modified Lentz continued fraction. */
        double b = x + 1.0 - a, c = 1.0 / tiny, d = 1.0 / b, h = d;
        for (n = 1; n < 1000; n++) {
            const double an = -n * (n - a);
            double del;
            b += 2.0;
            d = an * d + b;
            if (fabs(d) < tiny) d = tiny;
            c = b + an / c;
            if (fabs(c) < tiny) c = tiny;
            d = 1.0 / d;
            del = d * c;
            h *= del;
            if (fabs(del - 1.0) < eps) break;
        }
        return exp(lead) * h;
    }
}

double osp_chi2_isf(double p, int dof)
{
    const double a = 0.5 * dof;
    double lo = 0.0, hi = dof > 1 ? (double)dof : 1.0;
    int k;
    if (!(p > 0.0 && p < 1.0) || dof < 1) return NAN;
    /* Q(a, x/2) falls from 1 to 0: bracket, then bisect to the last bit. */
    while (gamma_q(a, 0.5 * hi) > p) {
        lo = hi;
        hi *= 2.0;
    }
    for (k = 0; k < 200; k++) {
        const double mid = 0.5 * (lo + hi);
        if (mid <= lo || mid >= hi) break;
        if (gamma_q(a, 0.5 * mid) > p)
            lo = mid;
        else
            hi = mid;
    }
    return 0.5 * (lo + hi);
}

int osp_monitor_config_init(osp_monitor_config *cfg, double p_false_alarm, double p_consistent)
{
    int d;
    if (cfg == NULL || !(p_false_alarm > 0.0 && p_false_alarm < 1.0) || !(p_consistent > 0.0 && p_consistent < 1.0))
        return OSP_EINVAL;
    memset(cfg, 0, sizeof *cfg);
    cfg->chi2_threshold[0] = INFINITY;
    for (d = 1; d < 2 * OSP_MAX_SENSORS; d++) cfg->chi2_threshold[d] = osp_chi2_isf(p_false_alarm, d);
    cfg->fault_threshold_2dof = osp_chi2_isf(p_false_alarm, 2);
    cfg->consistent_threshold_2dof = osp_chi2_isf(p_consistent, 2);
    cfg->hold_off = 50;
    cfg->readmit_after = 25;
    cfg->max_excluded = 2;
    cfg->window = OSP_MONITOR_MAX_WINDOW < 50 ? OSP_MONITOR_MAX_WINDOW : 50;
    cfg->min_squal = -INFINITY;
    cfg->mismatch_rows = 50;
    return OSP_OK;
}

/* ------------------------------------------------------------------ patterns */


/* Pseudo-inverse of the symmetric [[a, b], [b, c]] as numpy's pinv(hermitian=True):
 * eigenvalues with |lambda| <= rcond * max|lambda| count as zero. out = {00, 01, 11}. */
static void pinv2(double a, double b, double c, double out[3])
{
    const double mean = 0.5 * (a + c), half = 0.5 * (a - c);
    const double rad = sqrt(half * half + b * b);
    const double l1 = mean + rad, l2 = mean - rad;
    const double smax = fmax(fabs(l1), fabs(l2)), cut = OSP_PINV_RCOND * smax;
    const int k1 = fabs(l1) > cut, k2 = fabs(l2) > cut;
    out[0] = out[1] = out[2] = 0.0;
    if (k1 && k2) {
        const double det = a * c - b * b;
        out[0] = c / det;
        out[1] = -b / det;
        out[2] = a / det;
    } else if (k1 || k2) {
        /* Rank one: v v^T / lambda for the kept eigenvalue's eigenvector v. */
        const double l = k1 ? l1 : l2;
        const double u0 = b, u1 = l - a, w0 = l - c, w1 = b;
        const double nu = u0 * u0 + u1 * u1, nw = w0 * w0 + w1 * w1;
        const double v0 = nu >= nw ? u0 : w0, v1 = nu >= nw ? u1 : w1, nv = nu >= nw ? nu : nw;
        if (nv > 0.0) {
            out[0] = v0 * v0 / (nv * l);
            out[1] = v0 * v1 / (nv * l);
            out[2] = v1 * v1 / (nv * l);
        } else { /* b = 0 and l = a = c: a multiple of I, the other eigenvalue dropped */
            out[0] = out[2] = 0.5 / l;
        }
    }
}

static void pattern_setup(const osp_monitor *mon, uint32_t mask, int win, osp_monitor_pattern *pat)
{
    const osp_layout *lay = mon->layout;
    osp_gain g;
    int j, a, b, k;
    osp_layout_gain(lay, mask, &g);
    memset(pat, 0, sizeof *pat);
    pat->mask = mask;
    pat->win = win;
    pat->solved = g.solved; /* observability is the geometry's: decided with the row's weights */
    pat->dof = 2 * osp_popcount32(mask) - 3;
    if (!g.solved) return;
    if (win) {
        /* P of the window sums: (sum_i w_win_i B_i^T B_i)^-1 over the used sensors. */
        double info[6] = {0, 0, 0, 0, 0, 0};
        for (j = 0; j < lay->n_sensors; j++) {
            const double r = mon->weight_win_per_count2[j] / lay->weight_per_count2[j];
            if (!((mask >> j) & 1u)) continue;
            for (k = 0; k < 6; k++) info[k] += r * lay->info_rad2inv[j][k];
        }
        if (!osp_internal_sym3_inverse(info, lay->info_max_rad2inv, pat->cov_rad2)) {
            pat->solved = 0;
            return;
        }
    } else {
        memcpy(pat->cov_rad2, g.cov_rad2, sizeof pat->cov_rad2);
    }
    for (j = 0; j < lay->n_sensors; j++) {
        const double(*B)[3] = lay->reading_counts_per_rad[j];
        const double sign = ((mask >> j) & 1u) ? -1.0 : 1.0, var = win ? mon->var_win_count2[j] : mon->var_count2[j];
        double BP[2][3], S[2][2];
        for (a = 0; a < 2; a++)
            for (k = 0; k < 3; k++)
                BP[a][k] = B[a][0] * pat->cov_rad2[0][k] + B[a][1] * pat->cov_rad2[1][k] + B[a][2] * pat->cov_rad2[2][k];
        for (a = 0; a < 2; a++)
            for (b = 0; b < 2; b++) S[a][b] = BP[a][0] * B[b][0] + BP[a][1] * B[b][1] + BP[a][2] * B[b][2];
        /* C_j = sigma_j^2 I - B_j P B_j^T (used: residual) or + (not used: prediction). */
        pinv2(var + sign * S[0][0], sign * 0.5 * (S[0][1] + S[1][0]), var + sign * S[1][1], pat->cinv_per_count2[j]);
    }
}

/* Used sensors of the pattern whose exclusion leaves an observable set with dof >= 1. */
static uint32_t pattern_isolable(const osp_monitor *mon, osp_monitor_pattern *pat)
{
    if (!pat->isolable_done) {
        osp_gain g;
        int j;
        pat->isolable = 0;
        for (j = 0; j < mon->layout->n_sensors; j++) {
            const uint32_t bit = (uint32_t)1 << j, m2 = pat->mask & ~bit;
            if (!(pat->mask & bit) || 2 * osp_popcount32(m2) - 3 < 1) continue;
            osp_layout_gain(mon->layout, m2, &g);
            if (g.solved) pat->isolable |= bit;
        }
        pat->isolable_done = 1;
    }
    return pat->isolable;
}

/* The pattern of `mask` (win: of window sums), from the cache (least recently used slot
 * replaced). */
static osp_monitor_pattern *get_pattern(osp_monitor *mon, uint32_t mask, int win)
{
    osp_monitor_pattern *slot = &mon->cache[0];
    int i;
    win = win && mon->win_differs;
    if (mask == mon->layout->full_mask) return win ? &mon->full_win : &mon->full;
    mon->clock++;
    for (i = 0; i < OSP_MONITOR_CACHE; i++) {
        osp_monitor_pattern *p = &mon->cache[i];
        if (p->stamp != 0 && p->mask == mask && p->win == win) {
            p->stamp = mon->clock;
            return p;
        }
        if (p->stamp < slot->stamp) slot = p;
    }
    pattern_setup(mon, mask, win, slot);
    slot->stamp = mon->clock;
    return slot;
}

/* One residual test: chi2 of the sensors in `mask` and every sensor's t_j. */
typedef struct {
    osp_monitor_pattern *pat; /* valid until the next get_pattern() */
    int solved, dof;
    double x2;
    double t[OSP_MAX_SENSORS];
} test_result;

static void run_test(osp_monitor *mon, const double *c, uint32_t mask, int win, test_result *res)
{
    const osp_layout *lay = mon->layout;
    const int N = lay->n_sensors;
    osp_monitor_pattern *p = get_pattern(mon, mask, win);
    const double *w = p->win ? mon->weight_win_per_count2 : lay->weight_per_count2;
    double btwc[3] = {0.0, 0.0, 0.0}, phi[3];
    int j, k;
    res->pat = p;
    res->solved = p->solved;
    res->dof = p->solved ? p->dof : 0;
    res->x2 = NAN;
    if (!p->solved) return;
    /* phi = P B^T W c over the used sensors (paper eq. 7). */
    for (j = 0; j < N; j++) {
        if (!((mask >> j) & 1u)) continue;
        for (k = 0; k < 3; k++)
            btwc[k] += w[j] *
                       (lay->reading_counts_per_rad[j][0][k] * c[2 * j] + lay->reading_counts_per_rad[j][1][k] * c[2 * j + 1]);
    }
    for (k = 0; k < 3; k++) phi[k] = p->cov_rad2[k][0] * btwc[0] + p->cov_rad2[k][1] * btwc[1] + p->cov_rad2[k][2] * btwc[2];
    res->x2 = 0.0;
    for (j = 0; j < N; j++) {
        const double(*B)[3] = lay->reading_counts_per_rad[j];
        const double *ci = p->cinv_per_count2[j];
        const double r0 = c[2 * j] - (B[0][0] * phi[0] + B[0][1] * phi[1] + B[0][2] * phi[2]);
        const double r1 = c[2 * j + 1] - (B[1][0] * phi[0] + B[1][1] * phi[1] + B[1][2] * phi[2]);
        if ((mask >> j) & 1u) res->x2 += w[j] * (r0 * r0 + r1 * r1);
        res->t[j] = r0 * (ci[0] * r0 + ci[1] * r1) + r1 * (ci[1] * r0 + ci[2] * r1);
    }
}

/* ------------------------------------------------------------------ monitor */

int osp_monitor_init(osp_monitor *mon, const osp_layout *lay, const osp_monitor_config *cfg)
{
    int i, j, d, N;
    osp_gain g;
    if (mon == NULL || lay == NULL || cfg == NULL) return OSP_EINVAL;
    if (cfg->hold_off < 0 || cfg->readmit_after < 0 || cfg->max_excluded < 0 || cfg->window < 0 ||
        cfg->window > OSP_MONITOR_MAX_WINDOW || cfg->mismatch_rows < 0)
        return OSP_EINVAL;
    N = lay->n_sensors;
    for (d = 1; d <= 2 * N - 3; d++)
        if (!(cfg->chi2_threshold[d] > 0.0)) return OSP_EINVAL;
    if (!(cfg->fault_threshold_2dof > 0.0) || !(cfg->consistent_threshold_2dof > 0.0)) return OSP_EINVAL;
    memset(mon, 0, sizeof *mon);
    mon->layout = lay;
    mon->cfg = *cfg;
    mon->cfg.chi2_threshold[0] = INFINITY;
    for (i = 0; i < N; i++) {
        mon->var_count2[i] = 1.0 / lay->weight_per_count2[i];
        /* Window sums / sqrt(W): white noise keeps its variance, the rounding errors
         * telescope to the two at the window's ends (monitor.py, "Window noise"). */
        if (cfg->window > 0 && lay->round_var_count2[i] > 0.0) {
            mon->var_win_count2[i] = lay->white_var_count2[i] + 2.0 * lay->round_var_count2[i] / cfg->window;
            mon->win_differs = 1;
        } else {
            mon->var_win_count2[i] = mon->var_count2[i];
        }
        mon->weight_win_per_count2[i] = 1.0 / mon->var_win_count2[i];
    }
    /* Redundancy (monitor.redundancy): j is undetectable if the others do not observe all
     * axes; i and j are inseparable if the sensors other than both do not. */
    mon->can_isolate = 2 * N - 3 >= 1;
    for (j = 0; j < N; j++) {
        const uint32_t m = lay->full_mask & ~((uint32_t)1 << j);
        osp_layout_gain(lay, m, &g);
        if (!g.solved) mon->undetectable |= (uint32_t)1 << j;
        for (i = j + 1; i < N; i++) {
            osp_layout_gain(lay, m & ~((uint32_t)1 << i), &g);
            if (!g.solved) mon->can_isolate = 0;
        }
    }
    if (mon->undetectable) mon->can_isolate = 0;
    mon->exclusion = mon->can_isolate && cfg->max_excluded > 0;
    pattern_setup(mon, lay->full_mask, 0, &mon->full);
    if (mon->win_differs) pattern_setup(mon, lay->full_mask, 1, &mon->full_win);
    osp_monitor_reset(mon);
    return OSP_OK;
}

void osp_monitor_reset(osp_monitor *mon)
{
    int i;
    mon->excluded = 0;
    mon->score = 0;
    mon->suspended = 0;
    mon->n_rows = 0;
    mon->ring_pos = 0;
    for (i = 0; i < OSP_MAX_SENSORS; i++) mon->hold[i] = mon->good[i] = mon->run_len[i] = 0;
    memset(mon->cum_counts, 0, sizeof mon->cum_counts);
    memset(mon->ring, 0, sizeof mon->ring);
}

unsigned osp_monitor_step(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec)
{
    const osp_layout *lay = mon->layout;
    const osp_monitor_config *cfg = &mon->cfg;
    const double *T = cfg->chi2_threshold;
    const int N = lay->n_sensors, W = cfg->window;
    double c[2 * OSP_MAX_SENSORS], cw[2 * OSP_MAX_SENSORS];
    uint32_t key_valid = 0, key_win = 0, key, newly = 0, row_excluded;
    unsigned flags = 0;
    test_result r, rw;
    int j, have_w, tested;

    /* Readings: finite dx and dy, and surface quality not below the gate. */
    for (j = 0; j < N; j++) {
        int ok = fabs(counts[2 * j]) <= OSP_MAX_COUNT && fabs(counts[2 * j + 1]) <= OSP_MAX_COUNT; /* no NaN */
        if (ok && squal != NULL && squal[j] < cfg->min_squal) ok = 0; /* NaN squal: not gated */
        c[2 * j] = ok ? counts[2 * j] : 0.0;
        c[2 * j + 1] = ok ? counts[2 * j + 1] : 0.0;
        if (ok) key_valid |= (uint32_t)1 << j;
    }
    /* Window sums over the last W rows / sqrt(W), as differences of running sums (the
     * reference's cumsum); a sensor joins the window test once it read W rows in a row. */
    if (W > 0) {
        const double sw = sqrt((double)W);
        double *old = mon->ring[mon->ring_pos];
        for (j = 0; j < 2 * N; j++) {
            mon->cum_counts[j] += c[j];
            cw[j] = (mon->cum_counts[j] - old[j]) / sw;
            old[j] = mon->cum_counts[j];
        }
        mon->ring_pos = mon->ring_pos + 1 == W ? 0 : mon->ring_pos + 1;
        for (j = 0; j < N; j++) {
            const uint32_t bit = (uint32_t)1 << j;
            mon->run_len[j] = (key_valid & bit) ? (mon->run_len[j] < W ? mon->run_len[j] + 1 : W) : 0;
            if (mon->run_len[j] >= W) key_win |= bit;
        }
    }
    mon->n_rows++;

    if (!mon->exclusion || mon->suspended) {
        /* Too little redundancy to isolate (or max_excluded = 0): detect and flag only. */
        int fail_row, fail_win = 0;
        run_test(mon, c, key_valid, 0, &r);
        if (r.solved && r.dof < 1) flags |= OSP_FLAG_UNMONITORED;
        fail_row = r.solved && r.dof >= 1 && r.x2 > T[r.dof];
        if (key_win) {
            run_test(mon, cw, key_win, 1, &rw);
            fail_win = rw.solved && rw.dof >= 1 && rw.x2 > T[rw.dof];
        }
        /* Nothing can be excluded: every failure stays unresolved (the window's too). */
        if (fail_row || fail_win) flags |= OSP_FLAG_ALARM | OSP_FLAG_UNRESOLVED | (fail_row ? 0u : OSP_FLAG_SLOW);
        if (mon->suspended && r.solved && r.dof >= 1) {
            /* Monitor._step_suspended: the score falls with every passing row. */
            if (fail_row || fail_win) {
                if (mon->score < cfg->mismatch_rows) mon->score++;
            } else if (--mon->score <= 0) {
                mon->score = 0;
                mon->suspended = 0;
            }
        }
        dec->used = key_valid;
        dec->excluded = 0;
        dec->chi2 = r.x2;
        dec->dof = r.dof;
        dec->flags = flags;
        return flags;
    }

    /* Monitor.step, line by line. */
    key = key_valid & ~mon->excluded;
    run_test(mon, c, key, 0, &r);
    have_w = key_win != 0;
    if (have_w) run_test(mon, cw, key & key_win, 1, &rw);
    tested = r.solved && r.dof >= 1;
    if (!r.solved) {
        /* unsolvable: nothing to test, the estimator flags the row */
    } else if (r.dof < 1) {
        flags |= OSP_FLAG_UNMONITORED;
    } else {
        for (;;) {
            const int fail_row = r.x2 > T[r.dof];
            const int fail_win = have_w && rw.solved && rw.dof >= 1 && rw.x2 > T[rw.dof];
            const test_result *src = fail_row ? &r : &rw;
            uint32_t iso, key2;
            double best = -INFINITY;
            int jbest = -1;
            test_result r2;
            if (!(fail_row || fail_win)) break;
            flags |= fail_row ? OSP_FLAG_ALARM : (OSP_FLAG_ALARM | OSP_FLAG_SLOW);
            /* Leave-one-out: the isolable sensor whose exclusion lowers the failing
             * statistic most (the first of equal ones, as numpy.argmax). */
            iso = pattern_isolable(mon, src->pat);
            for (j = 0; j < N; j++)
                if (((iso >> j) & 1u) && src->t[j] > best) {
                    best = src->t[j];
                    jbest = j;
                }
            /* A test (row or window) that still fails after the allowed exclusions leaves
             * the row unresolved. */
            if (jbest < 0 || !isfinite(best) || osp_popcount32(mon->excluded) >= cfg->max_excluded) {
                flags |= OSP_FLAG_UNRESOLVED;
                break;
            }
            key2 = key & ~((uint32_t)1 << jbest);
            run_test(mon, c, key2, 0, &r2);
            if (!r2.solved || r2.dof < 1) {
                flags |= OSP_FLAG_UNRESOLVED;
                break;
            }
            mon->excluded |= (uint32_t)1 << jbest;
            newly |= (uint32_t)1 << jbest;
            mon->hold[jbest] = cfg->hold_off;
            mon->good[jbest] = 0;
            key = key2;
            r = r2;
            if (have_w) run_test(mon, cw, key & key_win, 1, &rw);
        }
    }
    row_excluded = mon->excluded;
    /* Re-admission bookkeeping for the sensors excluded before this row: judged by their
     * prediction error from the sensors in use, in this row and over the window. */
    for (j = 0; j < N; j++) {
        const uint32_t bit = (uint32_t)1 << j;
        if (!(row_excluded & bit) || (newly & bit)) continue;
        if ((key_valid & bit) && r.solved) {
            const double tj = r.t[j];
            const double twj = (have_w && rw.solved && (key_win & bit)) ? rw.t[j] : NAN;
            int ok;
            if (tj > cfg->fault_threshold_2dof || twj > cfg->fault_threshold_2dof) {
                mon->hold[j] = cfg->hold_off;
                mon->good[j] = 0;
                continue;
            }
            /* The window's verdict counts where the sensor has one (NaN: no full window,
             * e.g. after a dropout); the row's always does. */
            ok = tj <= cfg->consistent_threshold_2dof && !(twj > cfg->consistent_threshold_2dof);
            mon->good[j] = ok ? mon->good[j] + 1 : 0;
        }
        if (mon->hold[j] > 0) mon->hold[j]--;
        if (mon->hold[j] == 0 && mon->good[j] >= cfg->readmit_after) mon->excluded &= ~bit;
    }
    if (tested) {
        /* Suspension score (Monitor.step): exclusion that does not resolve is suspended. */
        if (flags & OSP_FLAG_UNRESOLVED)
            mon->score++;
        else if (mon->score > 0)
            mon->score--;
        if (cfg->mismatch_rows > 0 && mon->score >= cfg->mismatch_rows) {
            mon->suspended = 1;
            mon->excluded = 0;
            for (j = 0; j < N; j++) mon->hold[j] = mon->good[j] = 0;
        }
    }
    dec->used = key;
    dec->excluded = row_excluded;
    dec->chi2 = r.x2;
    dec->dof = r.dof;
    dec->flags = flags;
    return flags;
}

unsigned osp_update_monitored(osp_estimator *est, osp_monitor *mon, const double counts[], const double squal[],
                              osp_sample *out, osp_decision *dec)
{
    osp_decision d_s;
    osp_sample o_s;
    osp_decision *d = dec != NULL ? dec : &d_s;
    osp_sample *o = out != NULL ? out : &o_s;
    osp_monitor_step(mon, counts, squal, d);
    osp_update_masked(est, counts, d->used, o);
    o->flags |= d->flags;
    return o->flags;
}

size_t osp_run_monitored(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                         double *quat, double *euler_deg, double *phi_rad, double *cov_c_rad2,
                         double *sigma_euler_deg, int64_t *n_used, int64_t *flags, double *chi2, int64_t *chi2_dof,
                         int64_t *excluded)
{
    const size_t stride = 2 * (size_t)est->layout->n_sensors, N = (size_t)est->layout->n_sensors;
    size_t r, unsolved = 0;
    osp_sample o;
    osp_decision d;
    if (!est->with_cov) cov_c_rad2 = sigma_euler_deg = NULL;
    for (r = 0; r < n; r++) {
        const unsigned f = osp_update_monitored(est, mon, counts + r * stride, squal ? squal + r * N : NULL, &o, &d);
        if (quat) memcpy(quat + 4 * r, o.quat, sizeof o.quat);
        if (euler_deg) memcpy(euler_deg + 3 * r, o.euler_deg, sizeof o.euler_deg);
        if (phi_rad) memcpy(phi_rad + 3 * r, o.phi_rad, sizeof o.phi_rad);
        if (cov_c_rad2) memcpy(cov_c_rad2 + 9 * r, o.cov_c_rad2, sizeof o.cov_c_rad2);
        if (sigma_euler_deg) memcpy(sigma_euler_deg + 3 * r, o.sigma_euler_deg, sizeof o.sigma_euler_deg);
        if (n_used) n_used[r] = o.n_used;
        if (flags) flags[r] = (int64_t)f;
        if (chi2) chi2[r] = d.chi2;
        if (chi2_dof) chi2_dof[r] = d.dof;
        if (excluded) excluded[r] = (int64_t)d.excluded;
        unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
    }
    return unsolved;
}
