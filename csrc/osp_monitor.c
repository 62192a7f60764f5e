/*
 * optosphere integrity monitor: see osp_monitor.h for the contract. The NumPy reference
 * is src/optosphere/monitor.py (Monitor.step, which this file follows line by line);
 * tests/test_monitor_c.py checks that both make the same decisions.
 */
#include "osp_monitor.h"
#include "osp_internal.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

/* SSE2 (every x86-64) for the residuals of a double build: two counts per operation, the
 * same operations in the same order as the scalar code (the same bits). */
#if defined(__SSE2__) && !OSP_MONITOR_FLOAT && !defined(OSP_NO_SIMD)
#include <emmintrin.h>
#define OSP_MONITOR_SSE2 1
#else
#define OSP_MONITOR_SSE2 0
#endif

/* AVX2 where the CPU has it, chosen at run time (osp_monitor.avx2, set by osp_monitor_init):
 * the per-row path (monitor_step_body with its row test, run_win_test_body) compiled twice,
 * once for AVX2. That clone runs the same operations in VEX encoding (three operands: no
 * register copies) and its 2N-wide loops (readings and running sums, phi = L c, the row's
 * residuals) two sensors per operation, each lane the same operation and every sum added
 * in the SSE2 code's order; AVX2 implies no FMA, so nothing is contracted: the same bits
 * (tests/test_c_core.py runs both on tests/c/monitor_trace.c). ~240 fewer instructions of a
 * monitored row (bench_core, octant). One difference of method, not of decisions: the clone
 * computes the window test in every row (win_test_all_avx2) instead of skipping it by a
 * carried bound; its short form's sums in four lanes round differently in the last bits,
 * within the bound that lets the residuals decide near the threshold. GNU C (gcc, clang) on x86 only: target attribute,
 * __builtin_cpu_supports; never in a firmware build. -DOSP_NO_AVX2 turns it off. Not on
 * 32-bit x86 (its x87 arithmetic in the SSE2 code's scalar sums would differ from the clone's
 * SSE arithmetic), not on Windows (MinGW GCC spills 256-bit registers to 16-byte aligned stack
 * slots with aligned moves: GCC bug 54412) and not on macOS (Apple's toolchain does not always
 * provide __builtin_cpu_supports' ___cpu_model): the SSE2 code there. */
#if OSP_MONITOR_SSE2 && defined(__GNUC__) && defined(__x86_64__) && !defined(_WIN32) && !defined(__APPLE__) && \
    !defined(OSP_NO_AVX2) && OSP_MAX_SENSORS >= 2 /* pairs of sensors */
#define OSP_MONITOR_AVX2 1
#include <immintrin.h>
#define OSP_TARGET_AVX2 __attribute__((target("avx2")))
#define OSP_CLONED_INLINE inline __attribute__((always_inline)) /* a body inlined into both clones */
#else
#define OSP_MONITOR_AVX2 0
#define OSP_CLONED_INLINE
#endif

/* Index of the lowest set bit of m != 0. */
static int lowest_bit(uint32_t m)
{
#if defined(__GNUC__)
    return __builtin_ctz(m);
#else
    int j = 0;
    while (!(m & 1u)) {
        m >>= 1;
        j++;
    }
    return j;
#endif
}

/* OSP_MONITOR_FAST_WINDOW (osp_monitor.h): the window statistic's short form and the
 * window test skipped while a carried bound shows it passes (osp_monitor.row_root). */
#define OSP_WIN_SKIP OSP_MONITOR_FAST_WINDOW
#define OSP_U 1.1102230246251565e-16 /* 2^-53, the unit roundoff of double */

#if OSP_MONITOR_CACHE < 2
#error "OSP_MONITOR_CACHE must be at least 2 (a row holds its row and window patterns)"
#endif
#if OSP_MONITOR_CACHE_WAYS < 2 || OSP_MONITOR_CACHE % OSP_MONITOR_CACHE_WAYS != 0
#error "OSP_MONITOR_CACHE_WAYS must be at least 2 and divide OSP_MONITOR_CACHE"
#endif

/* numpy.linalg.pinv(..., rcond=1e-9, hermitian=True) of the 2x2 C_j (as the reference). */
#define OSP_PINV_RCOND 1e-9

/* ------------------------------------------------------------------ chi-square quantile */

/* log Gamma(dof / 2), re-entrant: libm's lgamma writes the global `signgam` (a data race
 * when two threads compute thresholds; C99 has no lgamma_r). Half the dof is a whole or a
 * half-integer, so Gamma is a product: (m-1)! or sqrt(pi) (1/2)(3/2)...(m-1/2), exact to
 * ~1e-14 relative; beyond a = 100 (where the product would near overflow) Stirling's
 * series, whose first omitted term is < 1e-20 there. */
static double lgamma_half_dof(int dof)
{
    const double a = 0.5 * dof;
    if (a <= 100.0) {
        double g = (dof % 2 == 0) ? 1.0 : 1.7724538509055160273; /* Gamma(1) or Gamma(1/2) */
        double f;
        for (f = (dof % 2 == 0) ? 1.0 : 0.5; f < a - 0.25; f += 1.0) g *= f; /* Gamma(f + 1) = f Gamma(f) */
        return log(g);
    } else {
        const double r = 1.0 / a, r2 = r * r;
        return (a - 0.5) * log(a) - a + 0.91893853320467274178 /* log(2 pi) / 2 */ +
               r * (1.0 / 12.0 - r2 * (1.0 / 360.0 - r2 * (1.0 / 1260.0 - r2 * (1.0 / 1680.0 - r2 / 1188.0))));
    }
}

/* Regularised incomplete gammas P(a, x) and Q(a, x) = 1 - P (Numerical Recipes' gser /
 * gcf: the series where it converges fast and gives P to full relative precision, the
 * continued fraction where it gives Q so), and the density x^(a-1) e^-x / Gamma(a).
 * lg = log Gamma(a). */
static void gamma_pq(double a, double x, double lg, double *P, double *Q, double *dens)
{
    const double eps = 1e-16, tiny = 1e-300;
    const double lead = -x + a * log(x) - lg;
    const double e = exp(lead);
    int n;
    *dens = e / x;
    if (x < a + 1.0) {
        double ap = a, del = 1.0 / a, sum = del;
        for (n = 0; n < 1000; n++) {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if (fabs(del) < fabs(sum) * eps) break;
        }
        *P = sum * e;
        *Q = 1.0 - *P;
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
        *Q = e * h;
        *P = 1.0 - *Q;
    }
}

/* Upper quantile of the standard normal law to ~4.5e-4 (Abramowitz & Stegun 26.2.23):
 * only the starting point of the Newton iteration below. */
static double normal_isf_rough(double p)
{
    const double q = p < 0.5 ? p : 1.0 - p;
    const double t = sqrt(-2.0 * log(q));
    const double z = t - (2.515517 + t * (0.802853 + t * 0.010328)) / (1.0 + t * (1.432788 + t * (0.189269 + t * 0.001308)));
    return p < 0.5 ? z : -z;
}

double osp_chi2_isf(double p, int dof)
{
    double a, lg, x, lo = 0.0, hi = OSP_INF, target;
    int k, upper;
    if (!(p > 0.0 && p < 1.0) || dof < 1) return OSP_NAN;
    a = 0.5 * dof;
    lg = lgamma_half_dof(dof);
    /* Solve log Q(a, x/2) = log p (or, for p > 1/2, log P = log(1 - p), exact by Sterbenz:
     * the tail that is small is the one known to full relative precision) by Newton's
     * method on x, kept inside a bracket that every step narrows (bisection if a step
     * leaves it). Start: Wilson-Hilferty's cube-root normal approximation, or the
     * small-x law P ~ (x/2)^a / Gamma(a + 1) where that fails. About 5 evaluations
     * instead of the ~60 of plain bisection. */
    upper = p <= 0.5;
    target = upper ? log(p) : log(1.0 - p);
    {
        const double h = 2.0 / (9.0 * dof), c = 1.0 - h + normal_isf_rough(p) * sqrt(h);
        x = dof * c * c * c;
        if (!(c > 0.3) && !upper) x = 2.0 * exp((target + lg + log(a)) / a);
        if (!(x > 0.0) || !isfinite(x)) x = dof;
    }
    for (k = 0; k < 200; k++) {
        double P, Q, dens, f, df, xn;
        gamma_pq(a, 0.5 * x, lg, &P, &Q, &dens);
        /* f rises with x in both forms: f = log p - log Q, or log P - log(1 - p). */
        f = upper ? target - log(Q) : log(P) - target;
        df = 0.5 * dens / (upper ? Q : P);
        if (f == 0.0) return x;
        if (f < 0.0)
            lo = x;
        else
            hi = x;
        xn = x - f / df;
        if (!(xn > lo && xn < hi)) xn = isfinite(hi) ? 0.5 * (lo + hi) : 2.0 * x; /* also catches NaN */
        if (fabs(xn - x) <= 2e-16 * x || xn == lo || xn == hi) return xn;
        x = xn;
    }
    return x;
}

int osp_monitor_config_init(osp_monitor_config *cfg, double p_false_alarm, double p_consistent)
{
    int d;
    if (cfg == NULL || !(p_false_alarm > 0.0 && p_false_alarm < 1.0) || !(p_consistent > 0.0 && p_consistent < 1.0))
        return OSP_EINVAL;
    memset(cfg, 0, sizeof *cfg);
    cfg->chi2_threshold[0] = OSP_INF;
    for (d = 1; d < 2 * OSP_MAX_SENSORS; d++) cfg->chi2_threshold[d] = osp_chi2_isf(p_false_alarm, d);
    cfg->fault_threshold_2dof = osp_chi2_isf(p_false_alarm, 2);
    cfg->consistent_threshold_2dof = osp_chi2_isf(p_consistent, 2);
    cfg->hold_off = 50;
    cfg->readmit_after = 25;
    cfg->max_excluded = 2;
    cfg->window = OSP_MONITOR_MAX_WINDOW < 50 ? OSP_MONITOR_MAX_WINDOW : 50;
    cfg->min_squal = -OSP_INF;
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
    /* The header only: the C_j^-1 table (most of the struct) is filled on demand. */
    memset(pat, 0, offsetof(osp_monitor_pattern, cinv_per_count2));
    pat->mask = mask;
    pat->win = win;
    pat->dof = 2 * osp_popcount32(mask) - 3;
    /* P only; each C_j^-1 when a t_j is first needed (pattern_cinv). Observability is the
     * geometry's: decided with the row's weights, also for window sums (whose P follows). */
    pat->solved = osp_layout_cov(lay, mask, win ? NULL : pat->cov_rad2);
    if (pat->solved && win) {
        /* P of the window sums: (sum_i w_win_i B_i^T B_i)^-1 over the used sensors. */
        double info[6] = {0, 0, 0, 0, 0, 0};
        int j, k;
        for (j = 0; j < lay->n_sensors; j++) {
            const double r = mon->var_count2[j] / mon->var_win_count2[j]; /* w_win / w */
            if (!((mask >> j) & 1u)) continue;
            for (k = 0; k < 6; k++) info[k] += r * lay->info_rad2inv[j][k];
        }
        pat->solved = osp_internal_sym3_inverse(info, lay->info_max_rad2inv, pat->cov_rad2);
    }
    if (pat->solved) {
        int j, k;
        double worst = 0.0;
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) {
                pat->cov_m[j][k] = (osp_mreal)pat->cov_rad2[j][k];
#if OSP_WIN_SKIP /* the window statistic's rounding bound */
                pat->kappa += fabs(pat->cov_rad2[j][k]) * mon->win_info_root[j][k];
#endif
            }
#if OSP_SP_FPU
        /* |d phi_j| <= sum_k |P_jk| 2^-31 max|(B^T W)_k| sum|c| */
        for (j = 0; j < 3; j++) {
            double row = 0.0;
            for (k = 0; k < 3; k++) row += fabs(pat->cov_rad2[j][k]) * mon->layout->btw_max_abs[k];
            worst = fmax(worst, row);
        }
        pat->fixed_max_sum = osp_fixed_max_sum(worst);
#else
        (void)worst;
#endif
    }
}

/* C_j^-1 of sensor j in the pattern: C_j = sigma_j^2 I - B_j P B_j^T (used: the residual's
 * covariance) or + (not used: the prediction error's). */
static const osp_mreal *pattern_cinv(const osp_monitor *mon, osp_monitor_pattern *pat, int j)
{
    const uint32_t bit = (uint32_t)1 << j;
    if (!(pat->cinv_done & bit)) {
        const double(*B)[3] = mon->layout->reading_counts_per_rad[j];
        const double(*P)[3] = (const double(*)[3])pat->cov_rad2;
        const double sign = (pat->mask & bit) ? -1.0 : 1.0;
        const double var = pat->win ? mon->var_win_count2[j] : mon->var_count2[j];
        double BP[2][3], S[2][2], ci[3];
        int a, b, k;
        for (a = 0; a < 2; a++)
            for (k = 0; k < 3; k++) BP[a][k] = B[a][0] * P[0][k] + B[a][1] * P[1][k] + B[a][2] * P[2][k];
        for (a = 0; a < 2; a++)
            for (b = 0; b < 2; b++) S[a][b] = BP[a][0] * B[b][0] + BP[a][1] * B[b][1] + BP[a][2] * B[b][2];
        pinv2(var + sign * S[0][0], sign * 0.5 * (S[0][1] + S[1][0]), var + sign * S[1][1], ci);
        for (k = 0; k < 3; k++) pat->cinv_per_count2[j][k] = (osp_mreal)ci[k];
        pat->cinv_done |= bit;
    }
    return pat->cinv_per_count2[j];
}

/* Used sensors of the pattern whose exclusion leaves an observable set with dof >= 1.
 * With at most one sensor missing the layout's redundancy tables answer; else a test solve
 * per candidate (patterns with two or more sensors out: rare, and cached). */
static uint32_t pattern_isolable(const osp_monitor *mon, osp_monitor_pattern *pat)
{
    if (!pat->isolable_done) {
        const uint32_t full = mon->layout->full_mask, missing = full & ~pat->mask;
        int j;
        pat->isolable = 0;
        if (2 * osp_popcount32(pat->mask) - 5 >= 1) { /* dof after one more exclusion */
            if (missing == 0) {
                pat->isolable = full & ~mon->undetectable;
            } else if ((missing & (missing - 1u)) == 0) {
                int i = 0;
                while (!((missing >> i) & 1u)) i++;
                pat->isolable = mon->pair_solvable[i] & pat->mask;
            } else {
                for (j = 0; j < mon->layout->n_sensors; j++) {
                    const uint32_t bit = (uint32_t)1 << j;
                    if ((pat->mask & bit) && osp_layout_cov(mon->layout, pat->mask & ~bit, NULL)) pat->isolable |= bit;
                }
            }
        }
        pat->isolable_done = 1;
    }
    return pat->isolable;
}

/* The pattern of `mask` (win: of window sums), from the cache: a set of
 * OSP_MONITOR_CACHE_WAYS slots chosen by a hash of the mask (all slots when the cache is
 * that small), its least recently used slot replaced. A large cache (the Python build's:
 * with readings missing the window's pattern changes every few rows, among dozens) then
 * costs one set's scan per lookup, and the last two patterns fetched always stay. */
static osp_monitor_pattern *get_cached_pattern(osp_monitor *mon, uint32_t mask, int win)
{
    const uint64_t key = (uint64_t)mask | (uint64_t)win << 32;
    int i, set, slot;
    mon->clock++;
    /* The pattern fetched last of its kind (row or window) first: a window test is mostly
     * recomputed for the same pattern (monitor_step, the carried bound). */
    slot = mon->last_slot[win];
    if (mon->cache_stamp[slot] != 0 && mon->cache_key[slot] == key) {
        mon->cache_stamp[slot] = mon->clock;
        return &mon->cache[slot];
    }
#if OSP_MONITOR_CACHE > OSP_MONITOR_CACHE_WAYS
    /* Fibonacci hashing: the product's top bits mix all of the mask's. */
    set = (int)(uint32_t)(((uint64_t)((mask ^ (uint32_t)win << 31) * 2654435769u) *
                           (OSP_MONITOR_CACHE / OSP_MONITOR_CACHE_WAYS)) >> 32) * OSP_MONITOR_CACHE_WAYS;
#else
    set = 0;
#endif
    slot = set;
    for (i = set; i < set + OSP_MONITOR_CACHE_WAYS; i++) {
        if (mon->cache_stamp[i] != 0 && mon->cache_key[i] == key) {
            mon->cache_stamp[i] = mon->clock;
            mon->last_slot[win] = i;
            return &mon->cache[i];
        }
        if (mon->cache_stamp[i] < mon->cache_stamp[slot]) slot = i;
    }
    pattern_setup(mon, mask, win, &mon->cache[slot]);
    mon->cache_stamp[slot] = mon->clock;
    mon->cache_key[slot] = key;
    mon->last_slot[win] = slot;
    return &mon->cache[slot];
}

/* The full pattern (most rows) without a call. */
static OSP_CLONED_INLINE osp_monitor_pattern *get_pattern(osp_monitor *mon, uint32_t mask, int win)
{
    int slot;
    win = win && mon->win_differs;
    if (mask == mon->layout->full_mask) return win ? &mon->full_win : &mon->full;
    /* get_cached_pattern's first look (the pattern of its kind fetched last) without the
     * call: with readings missing the window's pattern is not the full one in most rows, and
     * mostly the one before. The same clock and stamps as there. */
    slot = mon->last_slot[win];
    if (mon->cache_stamp[slot] != 0 && mon->cache_key[slot] == ((uint64_t)mask | (uint64_t)win << 32)) {
        mon->cache_stamp[slot] = ++mon->clock;
        return &mon->cache[slot];
    }
    return get_cached_pattern(mon, mask, win);
}

/* One residual test: chi2 of the sensors in `mask`; each sensor's t_j on demand (test_t).
 * `scale` multiplies both (1 for a row; 1/W for the window, whose counts are the plain
 * sums: chi2 of sums / sqrt(W) is chi2 of the sums / W). A row test solves its increment
 * in double (the estimator chains it); the residuals, the statistics and the window's
 * solve are in osp_mreal.
 *
 * Why the residuals themselves and not chi2 = c^T W c - phi^T (B^T W B) phi (which needs
 * no residual): that difference cancels. Its rounding error is ~n eps c^T W c, against a
 * chi2 of about its dof: with the octant's 0.35-count noise and 100-count readings
 * c^T W c ~ 1e6 for chi2 ~ 13, a relative error ~1e-10..1e-9 (the C = NumPy tolerance of
 * chi2 is 1e-9), with the 40000-count readings of a fast spin ~1e-5, and the window's sums
 * of W rows are W times larger still. The residuals cost 3 multiply-adds per count. */
typedef struct {
    osp_monitor_pattern *pat; /* valid until the next get_pattern() but one (cache >= 2) */
    double scale;
    int solved, dof;
    double x2;
    double phi[3];
    uint32_t mask, t_done;
    int r_done;         /* r holds the residuals */
    const osp_mreal *c; /* the tested counts: the caller's array, which outlives the result */
    osp_mreal phi_m[3];
    /* Every sensor's c_j - B_j phi (a residual if used, else a prediction error): a row
     * test's always, a window test's once its exact statistic or a t_j needs them. */
    osp_mreal r[OSP_MAX_SENSORS][2];
    double t[OSP_MAX_SENSORS];
} test_result;

/* The residuals of every sensor (one pass over B's columns, no per-sensor bookkeeping);
 * returns the weighted sum of squares of the sensors in res->mask. */
static osp_mreal residuals(const osp_monitor *mon, test_result *res, const osp_mreal *wm)
{
    const int N = mon->layout->n_sensors;
    const uint32_t mask = res->mask;
    const osp_mreal p0 = res->phi_m[0], p1 = res->phi_m[1], p2 = res->phi_m[2];
    const osp_mreal *cm = res->c;
    osp_mreal x2;
    int j;
    /* The dx and the dy terms summed apart (two SSE lanes), then added: no horizontal sum
     * per sensor; the scalar code keeps the same order (the same bits). */
#if OSP_MONITOR_SSE2
    const __m128d P0 = _mm_set1_pd(p0), P1 = _mm_set1_pd(p1), P2 = _mm_set1_pd(p2);
    __m128d acc = _mm_setzero_pd();
    const double *bt = mon->column_m[0][0], *cp = cm;
    double *rp = res->r[0];
    /* Pointers stepped, and no per-sensor mask test for the pattern of all sensors (most
     * rows): the same operations as the masked loop. */
#define OSP_RESIDUAL_PAIR                                                                                           \
    const __m128d v = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(bt), P0), _mm_mul_pd(_mm_loadu_pd(bt + 2), P1)), \
                                 _mm_mul_pd(_mm_loadu_pd(bt + 4), P2));                                              \
    const __m128d r = _mm_sub_pd(_mm_loadu_pd(cp), v);                                                              \
    _mm_storeu_pd(rp, r)
    if (mask == mon->layout->full_mask) {
        for (j = 0; j < N; j++, bt += 6, cp += 2, rp += 2) {
            OSP_RESIDUAL_PAIR;
            acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load1_pd(wm + j), _mm_mul_pd(r, r)));
        }
    } else {
        for (j = 0; j < N; j++, bt += 6, cp += 2, rp += 2) {
            OSP_RESIDUAL_PAIR;
            if ((mask >> j) & 1u) acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load1_pd(wm + j), _mm_mul_pd(r, r)));
        }
    }
#undef OSP_RESIDUAL_PAIR
    x2 = _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
#else
    osp_mreal x2a = 0, x2b = 0;
    for (j = 0; j < N; j++) {
        const osp_mreal(*Bt)[2] = mon->column_m[j];
        const osp_mreal r0 = cm[2 * j] - (Bt[0][0] * p0 + Bt[1][0] * p1 + Bt[2][0] * p2);
        const osp_mreal r1 = cm[2 * j + 1] - (Bt[0][1] * p0 + Bt[1][1] * p1 + Bt[2][1] * p2);
        res->r[j][0] = r0;
        res->r[j][1] = r1;
        if ((mask >> j) & 1u) {
            x2a += wm[j] * (r0 * r0);
            x2b += wm[j] * (r1 * r1);
        }
    }
    x2 = x2a + x2b;
#endif
    res->r_done = 1;
    return x2;
}

#if OSP_MONITOR_AVX2
/* A sensor pair's residuals c - B phi (osp_monitor.column4_m, P_k = {phi_k} x 4), each lane
 * the SSE2 loops' operations in their order: ((B0 phi0 + B1 phi1) + B2 phi2), then c - that. */
static inline OSP_TARGET_AVX2 __m256d pair_residuals_avx2(const double *bt, const double *cp, __m256d P0, __m256d P1,
                                                         __m256d P2)
{
    const __m256d v = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(bt), P0),
                                                  _mm256_mul_pd(_mm256_loadu_pd(bt + 4), P1)),
                                    _mm256_mul_pd(_mm256_loadu_pd(bt + 8), P2));
    return _mm256_sub_pd(_mm256_loadu_pd(cp), v);
}

/* The same for an odd N's last sensor (osp_monitor.column_m, two lanes). */
static inline OSP_TARGET_AVX2 __m128d odd_residual_avx2(const double *b2, const double *cp, __m256d P0, __m256d P1,
                                                       __m256d P2)
{
    const __m128d v = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(b2), _mm256_castpd256_pd128(P0)),
                                            _mm_mul_pd(_mm_loadu_pd(b2 + 2), _mm256_castpd256_pd128(P1))),
                                 _mm_mul_pd(_mm_loadu_pd(b2 + 4), _mm256_castpd256_pd128(P2)));
    return _mm_sub_pd(_mm_loadu_pd(cp), v);
}
#endif

#if OSP_MONITOR_AVX2
/* residuals() two sensors per operation: each lane the same operations, and a pair's
 * weighted squares (those of a sensor outside the mask ANDed to +0, which leaves a sum of
 * non-negative terms, never -0, unchanged) added one sensor after the other: the same bits. */
static OSP_TARGET_AVX2 double residuals_avx2(const osp_monitor *mon, test_result *res, const osp_mreal *wm)
{
    static const int64_t lanes[4][4] = {{0, 0, 0, 0}, {-1, -1, 0, 0}, {0, 0, -1, -1}, {-1, -1, -1, -1}};
    const int N = mon->layout->n_sensors;
    const uint32_t mask = res->mask;
    const __m256d P0 = _mm256_set1_pd(res->phi_m[0]), P1 = _mm256_set1_pd(res->phi_m[1]),
                  P2 = _mm256_set1_pd(res->phi_m[2]);
    const double *bt = mon->column4_m[0][0], *cp = res->c;
    double *rp = res->r[0];
    __m128d acc = _mm_setzero_pd();
    int j;
    for (j = 0; j + 1 < N; j += 2, bt += 12, cp += 4, rp += 4) {
        const __m256d r = pair_residuals_avx2(bt, cp, P0, P1, P2);
        /* {w_j, w_j, w_j+1, w_j+1} */
        const __m256d w = _mm256_permute4x64_pd(_mm256_castpd128_pd256(_mm_loadu_pd(wm + j)), 0x50);
        const __m256d in = _mm256_castsi256_pd(_mm256_loadu_si256((const __m256i *)(const void *)lanes[(mask >> j) & 3u]));
        const __m256d q = _mm256_and_pd(_mm256_mul_pd(w, _mm256_mul_pd(r, r)), in);
        _mm256_storeu_pd(rp, r);
        acc = _mm_add_pd(_mm_add_pd(acc, _mm256_castpd256_pd128(q)), _mm256_extractf128_pd(q, 1));
    }
    if (j < N) { /* an odd last sensor: residuals()'s step */
        const double *b2 = mon->column_m[j][0];
        const __m128d r = odd_residual_avx2(b2, cp, P0, P1, P2);
        _mm_storeu_pd(rp, r);
        if ((mask >> j) & 1u) acc = _mm_add_pd(acc, _mm_mul_pd(_mm_load1_pd(wm + j), _mm_mul_pd(r, r)));
    }
    res->r_done = 1;
    return _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
}
#endif

#if OSP_MONITOR_SSE2
/* The row test's chi2 when every sensor is used (most rows): the residuals' arithmetic, the
 * same bits as residuals(), without storing them (a t_j that a decision needs recomputes
 * them: test_t) and with one induction step per sensor. */
static double residual_x2_full(const osp_monitor *mon, const test_result *res)
{
    const int N = mon->layout->n_sensors;
    const __m128d P0 = _mm_set1_pd(res->phi_m[0]), P1 = _mm_set1_pd(res->phi_m[1]), P2 = _mm_set1_pd(res->phi_m[2]);
    const double *bt = mon->column_m[0][0], *cp = res->c, *wp = mon->weight2_m[0], *const end = cp + 2 * N;
    __m128d acc = _mm_setzero_pd();
    for (; cp != end; bt += 6, cp += 2, wp += 2) {
        const __m128d v = _mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_loadu_pd(bt), P0), _mm_mul_pd(_mm_loadu_pd(bt + 2), P1)),
                                     _mm_mul_pd(_mm_loadu_pd(bt + 4), P2));
        const __m128d r = _mm_sub_pd(_mm_loadu_pd(cp), v);
        acc = _mm_add_pd(acc, _mm_mul_pd(_mm_loadu_pd(wp), _mm_mul_pd(r, r)));
    }
    return _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
}
#endif

#if OSP_MONITOR_AVX2
/* residual_x2_full two sensors per operation (osp_monitor.column4_m): each lane the same
 * operations, and the pair's weighted squares added to the two-lane sum one sensor after
 * the other, as there: the same bits. */
static OSP_TARGET_AVX2 double residual_x2_full_avx2(const osp_monitor *mon, const test_result *res)
{
    const int N = mon->layout->n_sensors;
    const __m256d P0 = _mm256_set1_pd(res->phi_m[0]), P1 = _mm256_set1_pd(res->phi_m[1]),
                  P2 = _mm256_set1_pd(res->phi_m[2]);
    const double *bt = mon->column4_m[0][0], *cp = res->c, *wp = mon->weight2_m[0];
    __m128d acc = _mm_setzero_pd();
    int j;
    for (j = 0; j + 1 < N; j += 2, bt += 12, cp += 4, wp += 4) {
        const __m256d r = pair_residuals_avx2(bt, cp, P0, P1, P2);
        const __m256d q = _mm256_mul_pd(_mm256_loadu_pd(wp), _mm256_mul_pd(r, r));
        acc = _mm_add_pd(_mm_add_pd(acc, _mm256_castpd256_pd128(q)), _mm256_extractf128_pd(q, 1));
    }
    if (j < N) { /* an odd last sensor: residual_x2_full's step */
        const double *b2 = mon->column_m[j][0];
        const __m128d r = odd_residual_avx2(b2, cp, P0, P1, P2);
        acc = _mm_add_pd(acc, _mm_mul_pd(_mm_loadu_pd(wp), _mm_mul_pd(r, r)));
    }
    return _mm_cvtsd_f64(_mm_add_sd(acc, _mm_unpackhi_pd(acc, acc)));
}

/* The row's phi = L c (run_row_test's SSE2 loop) two pairs of counts per operation: each
 * pair's sum formed as there, and added to f0, f1, f2 pair after pair: the same bits. */
static OSP_TARGET_AVX2 void gain_solve_avx2(const osp_layout *lay, const double *c, double phi[3])
{
    const int n2 = 2 * lay->n_sensors;
    const double(*g)[2 * OSP_MAX_SENSORS] = (const double(*)[2 * OSP_MAX_SENSORS])lay->full.gain_rad_per_count;
    __m128d f01 = _mm_setzero_pd(), f2 = _mm_setzero_pd();
    int j;
    for (j = 0; j + 3 < n2; j += 4) {
        const __m256d ab = _mm256_loadu_pd(c + j);
        const __m256d q0 = _mm256_mul_pd(_mm256_loadu_pd(g[0] + j), ab), q1 = _mm256_mul_pd(_mm256_loadu_pd(g[1] + j), ab),
                      q2 = _mm256_mul_pd(_mm256_loadu_pd(g[2] + j), ab);
        /* {pair j of f0, of f1, pair j + 2 of f0, of f1} and {pair j of f2 (twice), pair j + 2 (twice)} */
        const __m256d s01 = _mm256_add_pd(_mm256_unpacklo_pd(q0, q1), _mm256_unpackhi_pd(q0, q1));
        const __m256d s2 = _mm256_hadd_pd(q2, q2);
        f01 = _mm_add_pd(_mm_add_pd(f01, _mm256_castpd256_pd128(s01)), _mm256_extractf128_pd(s01, 1));
        f2 = _mm_add_sd(_mm_add_sd(f2, _mm256_castpd256_pd128(s2)), _mm256_extractf128_pd(s2, 1));
    }
    if (j < n2) { /* an odd last sensor */
        const __m128d ab = _mm_loadu_pd(c + j);
        const __m128d q0 = _mm_mul_pd(_mm_loadu_pd(g[0] + j), ab), q1 = _mm_mul_pd(_mm_loadu_pd(g[1] + j), ab),
                      q2 = _mm_mul_pd(_mm_loadu_pd(g[2] + j), ab);
        f01 = _mm_add_pd(f01, _mm_add_pd(_mm_unpacklo_pd(q0, q1), _mm_unpackhi_pd(q0, q1)));
        f2 = _mm_add_sd(f2, _mm_add_sd(q2, _mm_unpackhi_pd(q2, q2)));
    }
    phi[0] = _mm_cvtsd_f64(f01);
    phi[1] = _mm_cvtsd_f64(_mm_unpackhi_pd(f01, f01));
    phi[2] = _mm_cvtsd_f64(f2);
}
#endif

static void test_start(osp_monitor_pattern *p, uint32_t mask, const osp_mreal *cm, double scale, test_result *res)
{
    res->pat = p;
    res->scale = scale;
    res->solved = p->solved;
    res->dof = p->solved ? p->dof : 0;
    res->x2 = OSP_NAN;
    res->mask = mask;
    res->t_done = 0;
    res->r_done = 0;
    res->c = cm;
}

/* The row test: c (double: the row's solve, which the estimator chains) and cm (the same
 * counts in osp_mreal: the statistics). Inlined into each caller in the SSE2 build (GCC,
 * clang): the call and its set-up were ~30 instructions of every row; firmware builds keep
 * one copy. */
#if OSP_MONITOR_SSE2 && defined(__GNUC__)
#define OSP_ROW_TEST_INLINE inline __attribute__((always_inline))
#else
#define OSP_ROW_TEST_INLINE
#endif
static OSP_ROW_TEST_INLINE void run_row_test(osp_monitor *mon, const double *c, const osp_mreal *cm, uint32_t mask,
                                             test_result *res, const int avx2)
{
    const osp_layout *lay = mon->layout;
    const int N = lay->n_sensors;
    osp_monitor_pattern *p = get_pattern(mon, mask, 0);
    int j;
#if OSP_SP_FPU
    double btwc_fx[3];
    int k;
#endif
    (void)avx2; /* read only by the AVX2 clone */
    test_start(p, mask, cm, 1.0, res);
    if (!p->solved) return;
#if OSP_SP_FPU
    if (mask == lay->full_mask && osp_solve_full_fixed(lay, c, res->phi)) {
        /* solved in fixed point, as osp_update does it in this build */
    } else if (osp_btwc_fixed(lay, c, mask, p->fixed_max_sum, btwc_fx)) {
        for (k = 0; k < 3; k++)
            res->phi[k] = p->cov_rad2[k][0] * btwc_fx[0] + p->cov_rad2[k][1] * btwc_fx[1] + p->cov_rad2[k][2] * btwc_fx[2];
    } else
#endif
#if OSP_MONITOR_AVX2
    if (avx2 && mask == lay->full_mask) {
        gain_solve_avx2(lay, c, res->phi);
    } else
#endif
    if (mask == lay->full_mask) {
        /* phi = L c with the layout's precomputed gain (paper eq. 7), as osp_update (the
         * same operations in the same order: the same bits). */
        const double(*g)[2 * OSP_MAX_SENSORS] = (const double(*)[2 * OSP_MAX_SENSORS])lay->full.gain_rad_per_count;
        double f0 = 0.0, f1 = 0.0, f2 = 0.0;
#if OSP_MONITOR_SSE2
        __m128d f01 = _mm_setzero_pd(); /* {f0, f1}: both pair sums in one transpose and add */
        for (j = 0; j < 2 * N; j += 2) {
            /* {g_kj a, g_k(j+1) b} summed in that order: the scalar loop's bits */
            const __m128d ab = _mm_loadu_pd(c + j);
            const __m128d q0 = _mm_mul_pd(_mm_loadu_pd(g[0] + j), ab), q1 = _mm_mul_pd(_mm_loadu_pd(g[1] + j), ab),
                          q2 = _mm_mul_pd(_mm_loadu_pd(g[2] + j), ab);
            f01 = _mm_add_pd(f01, _mm_add_pd(_mm_unpacklo_pd(q0, q1), _mm_unpackhi_pd(q0, q1)));
            f2 += _mm_cvtsd_f64(_mm_add_sd(q2, _mm_unpackhi_pd(q2, q2)));
        }
        f0 = _mm_cvtsd_f64(f01);
        f1 = _mm_cvtsd_f64(_mm_unpackhi_pd(f01, f01));
#else
        for (j = 0; j < 2 * N; j += 2) {
            const double a = c[j], b = c[j + 1];
            f0 += g[0][j] * a + g[0][j + 1] * b;
            f1 += g[1][j] * a + g[1][j + 1] * b;
            f2 += g[2][j] * a + g[2][j + 1] * b;
        }
#endif
        res->phi[0] = f0;
        res->phi[1] = f1;
        res->phi[2] = f2;
    } else {
        /* phi = P B^T W c over the used sensors. */
        const double(*P)[3] = (const double(*)[3])p->cov_rad2;
        double b0 = 0.0, b1 = 0.0, b2 = 0.0;
        for (j = 0; j < N; j++) {
            const double(*B)[3] = lay->reading_counts_per_rad[j];
            const double w = lay->weight_per_count2[j], a = c[2 * j], b = c[2 * j + 1];
            if (!((mask >> j) & 1u)) continue;
            b0 += w * (B[0][0] * a + B[1][0] * b);
            b1 += w * (B[0][1] * a + B[1][1] * b);
            b2 += w * (B[0][2] * a + B[1][2] * b);
        }
        res->phi[0] = P[0][0] * b0 + P[0][1] * b1 + P[0][2] * b2;
        res->phi[1] = P[1][0] * b0 + P[1][1] * b1 + P[1][2] * b2;
        res->phi[2] = P[2][0] * b0 + P[2][1] * b1 + P[2][2] * b2;
    }
    res->phi_m[0] = (osp_mreal)res->phi[0];
    res->phi_m[1] = (osp_mreal)res->phi[1];
    res->phi_m[2] = (osp_mreal)res->phi[2];
    /* The row's chi2 is an output (to 1e-9 of the reference's): from the residuals. */
#if OSP_MONITOR_SSE2
    if (mask == lay->full_mask) {
#if OSP_MONITOR_AVX2
        res->x2 = avx2 ? residual_x2_full_avx2(mon, res) : residual_x2_full(mon, res); /* r_done stays 0 */
#else
        res->x2 = residual_x2_full(mon, res); /* r_done stays 0 */
#endif
        return;
    }
#endif
#if OSP_MONITOR_AVX2
    if (avx2) {
        res->x2 = residuals_avx2(mon, res, mon->weight_m);
        return;
    }
#endif
    res->x2 = (double)residuals(mon, res, mon->weight_m);
}

#if OSP_WIN_SKIP
/* Slack, in units of Z = sqrt(W chi2) (the root of a weighted residual sum of squares), for
 * every rounding the bound of the window statistic has to cover: the running sums' (each
 * within u |cum| of the exact sum of the rows' counts), the row statistics' and the
 * window test's own evaluation (within a few (N + kappa) u of sqrt(S) <= 2 max|cum| *
 * sqrt(sum w_win), the Cauchy-Schwarz bound of run_win_test). 1024 u covers the gamma
 * constants (at most 2N + 14 = 78) many times over; with cum_max = 1e6 counts the slack
 * is ~1e-6, against a margin of ~10 between a window statistic and its threshold. */
static double z_slack(const osp_monitor *mon, double kappa)
{
    /* slack_unit = 2048 u cum_max root_wsum (osp_monitor_step sets it with cum_max: this is
     * evaluated 2-3 times a row); its rounding is a few u of a slack meant many times over. */
    return mon->slack_unit * (1.0 + kappa) + 1024.0 * OSP_U;
}
#endif

/* A row's window sums: formed (cw, cw_m in the statistics' precision) only once a window
 * test of the row needs them whole (its residuals, a t_j); the short form of a double SSE2
 * build reads them from the ring (now - old: the same subtraction, the same bits). */
typedef struct {
    const double *now, *old; /* the ring's slots: this row's running sums, W rows before */
    double *cw;
    osp_mreal *cw_m;         /* = cw in double builds */
    int n2;
    int ready;
} window_src;

static void need_window_sums(window_src *ws)
{
    int j;
    if (ws->ready) return;
    for (j = 0; j < ws->n2; j++) ws->cw[j] = ws->now[j] - ws->old[j]; /* the 1 / sqrt(W): in the test's scale */
#if OSP_MONITOR_FLOAT
    for (j = 0; j < ws->n2; j++) ws->cw_m[j] = (osp_mreal)ws->cw[j];
#endif
    ws->ready = 1;
}

#if OSP_MONITOR_SSE2
static const double zero_row[2 * OSP_MAX_SENSORS]; /* now - 0: the formed sums themselves */
#endif

/* The window test of the sums cm (the plain sums: chi2 of sums / sqrt(W) is chi2 of the
 * sums / W, scale = 1/W). Only its comparison with the threshold matters (T: the
 * thresholds by dof), and in a double build that comes from
 *
 *     chi2 = (S - b^T P b) / W,   S = sum_j w_j |s_j|^2,  b = B^T W s   (one pass, no residuals)
 *
 * whose rounding error is at most  u S ((N + 3) + kappa (2N + 12))  (u = 2^-53; from
 * |fl(b) - b|_k <= gamma_(N+3) sum_j w_j |B_j e_k| |s_j| <= gamma_(N+3) sqrt(D_k S) by
 * Cauchy-Schwarz, and the same bound for the products with P: kappa = sum |P| sqrt(D D)).
 * Within twice that bound (plus 1e-9 T) of the threshold the statistic is recomputed from
 * the residuals, so every decision is the residual form's. With 100-count readings and
 * W = 50 the band is ~1e-7 of a threshold of ~30: the recomputation is rare. (A float
 * build, whose u is 2^-24, always takes the residuals.) */
static OSP_CLONED_INLINE void run_win_test_body(osp_monitor *mon, window_src *ws, uint32_t mask, double scale,
                                                const double *T, test_result *res, const int avx2)
{
    const osp_mreal *cm = ws->cw_m;
    osp_monitor_pattern *p = get_pattern(mon, mask, 1);
    const osp_mreal *wm = p->win ? mon->weight_win_m : mon->weight_m;
    const osp_mreal(*P)[3] = (const osp_mreal(*)[3])p->cov_m;
    osp_mreal b0 = 0, b1 = 0, b2 = 0, S = 0, p0, p1, p2;
    uint32_t m;
    (void)avx2; /* read only by the AVX2 clone */
    test_start(p, mask, cm, scale, res);
#if OSP_WIN_SKIP
    mon->win_bound = OSP_INF;
#endif
    if (!p->solved) return;
    /* The window's increment only serves its statistic: solved in osp_mreal. */
#if OSP_MONITOR_SSE2
    {
        /* The dx and dy terms in two lanes, added at the end: every term still passes
         * through at most N + 3 roundings, the bound's gamma below. */
        __m128d s2 = _mm_setzero_pd(), q0 = s2, q1 = s2, q2 = s2;
        const double *a = ws->ready ? ws->cw : ws->now, *z = ws->ready ? zero_row : ws->old;
        for (m = mask; m; m &= m - 1u) {
            const int j = lowest_bit(m);
            const double *bt = mon->column_m[j][0];
            const __m128d v = _mm_sub_pd(_mm_loadu_pd(a + 2 * j), _mm_loadu_pd(z + 2 * j));
            const __m128d wv = _mm_mul_pd(_mm_load1_pd(wm + j), v);
            s2 = _mm_add_pd(s2, _mm_mul_pd(wv, v));
            q0 = _mm_add_pd(q0, _mm_mul_pd(wv, _mm_loadu_pd(bt)));
            q1 = _mm_add_pd(q1, _mm_mul_pd(wv, _mm_loadu_pd(bt + 2)));
            q2 = _mm_add_pd(q2, _mm_mul_pd(wv, _mm_loadu_pd(bt + 4)));
        }
        S = _mm_cvtsd_f64(_mm_add_sd(s2, _mm_unpackhi_pd(s2, s2)));
        b0 = _mm_cvtsd_f64(_mm_add_sd(q0, _mm_unpackhi_pd(q0, q0)));
        b1 = _mm_cvtsd_f64(_mm_add_sd(q1, _mm_unpackhi_pd(q1, q1)));
        b2 = _mm_cvtsd_f64(_mm_add_sd(q2, _mm_unpackhi_pd(q2, q2)));
    }
#else
    need_window_sums(ws);
    for (m = mask; m; m &= m - 1u) {
        const int j = lowest_bit(m);
        const osp_mreal(*B)[3] = (const osp_mreal(*)[3])mon->reading_m[j];
        const osp_mreal w = wm[j], a = cm[2 * j], b = cm[2 * j + 1];
        S += w * (a * a + b * b);
        b0 += w * (B[0][0] * a + B[1][0] * b);
        b1 += w * (B[0][1] * a + B[1][1] * b);
        b2 += w * (B[0][2] * a + B[1][2] * b);
    }
#endif
    p0 = P[0][0] * b0 + P[0][1] * b1 + P[0][2] * b2;
    p1 = P[1][0] * b0 + P[1][1] * b1 + P[1][2] * b2;
    p2 = P[2][0] * b0 + P[2][1] * b1 + P[2][2] * b2;
    res->phi[0] = (double)p0;
    res->phi[1] = (double)p1;
    res->phi[2] = (double)p2;
    res->phi_m[0] = p0;
    res->phi_m[1] = p1;
    res->phi_m[2] = p2;
#if OSP_WIN_SKIP
    if (res->dof >= 1) {
        const double u = OSP_U;
        const int N = mon->layout->n_sensors;
        const double x2 = (S - (p0 * b0 + p1 * b1 + p2 * b2)) * scale;
        const double bound = 2.0 * u * S * scale * ((N + 4) + p->kappa * (2 * N + 14)) + 4.0 * u * fabs(x2);
        if (fabs(x2 - T[res->dof]) > 2.0 * bound + 1e-9 * T[res->dof]) {
            res->x2 = x2;
            /* The carried bound starts from Z of this window, the short form's error added. */
            const double hi = x2 + bound;
            mon->bound_mask = mask;
            mon->bound_kappa = p->kappa;
            mon->bound_dof = res->dof;
            mon->bound_limit = mon->cfg.window * T[res->dof] * (1.0 - 1e-9);
            mon->win_bound = sqrt((hi > 0.0 ? hi : 0.0) / scale) * (1.0 + 4.0 * u) + z_slack(mon, p->kappa);
            return;
        }
    }
#else
    (void)S;
    (void)T;
#endif
    need_window_sums(ws); /* the residuals read every sensor's */
#if OSP_MONITOR_AVX2
    res->x2 = (avx2 ? residuals_avx2(mon, res, wm) : (double)residuals(mon, res, wm)) * scale;
#else
    res->x2 = (double)residuals(mon, res, wm) * scale;
#endif
#if OSP_WIN_SKIP
    mon->win_bound = OSP_INF;
    if (res->dof >= 1 && res->x2 >= 0.0) {
        mon->bound_mask = mask;
        mon->bound_kappa = p->kappa;
        mon->bound_dof = res->dof;
        mon->bound_limit = mon->cfg.window * T[res->dof] * (1.0 - 1e-9);
        mon->win_bound = sqrt(res->x2 / scale) * (1.0 + 4.0 * OSP_U) + z_slack(mon, p->kappa);
    }
#endif
}

static void run_win_test_sse2(osp_monitor *mon, window_src *ws, uint32_t mask, double scale, const double *T,
                              test_result *res)
{
    run_win_test_body(mon, ws, mask, scale, T, res, 0);
}
#if OSP_MONITOR_AVX2
static OSP_TARGET_AVX2 void run_win_test_avx2(osp_monitor *mon, window_src *ws, uint32_t mask, double scale,
                                              const double *T, test_result *res)
{
    run_win_test_body(mon, ws, mask, scale, T, res, 1);
}
/* avx2: a constant of each clone of monitor_step_body, so the branch folds away. */
#define run_win_test(mon, ws, mask, scale, T, res) \
    (avx2 ? run_win_test_avx2(mon, ws, mask, scale, T, res) : run_win_test_sse2(mon, ws, mask, scale, T, res))
#else
#define run_win_test(mon, ws, mask, scale, T, res) run_win_test_sse2(mon, ws, mask, scale, T, res)
#endif

/* In the AVX2 clone the window test is win_test_all_avx2, in every row and without the
 * carried bound (avx2 is a constant of each clone: the branch folds away in the SSE2 one). */
#if !(OSP_MONITOR_AVX2 && OSP_WIN_SKIP)
#define win_test_all_avx2(mon, ws, mask, scale, T, res) ((void)0)
#endif

#if OSP_MONITOR_AVX2 && OSP_WIN_SKIP
/* The window test of the sensors in `mask` in the AVX2 clone, run in every row instead of
 * the skip by a carried bound: its short form two sensors per operation (sensors outside
 * the mask ANDed to +0), S and b summed in four lanes. Each term then passes through at most
 * N/2 + 4 roundings (N/2 + 5 for an odd N's last sensor), <= N + 3 for every N >= 2, so
 * run_win_test_body's error bound holds as it stands: where the short form passes by more
 * than twice that bound the residual form passes too. Only that verdict is taken from it;
 * any other goes to run_win_test_body. Why not the skip: the bound chain's sqrt and the
 * branch on it wait for the whole row test, and its verdict changes every few rows (the
 * bound grows by two row roots a row against a margin of ~2-3 rows), so the skip costs what
 * the test costs; this test is ~2x cheaper than the SSE2 loop over the mask's bits. */
static OSP_TARGET_AVX2 void win_test_all_avx2(osp_monitor *mon, window_src *ws, uint32_t mask, double scale,
                                               const double *T, test_result *res)
{
    static const int64_t lanes[4][4] = {{0, 0, 0, 0}, {-1, -1, 0, 0}, {0, 0, -1, -1}, {-1, -1, -1, -1}};
    const int N = mon->layout->n_sensors;
    osp_monitor_pattern *p = get_pattern(mon, mask, 1);
    const double *wm = p->win ? mon->weight_win_m : mon->weight_m;
    const double(*P)[3] = (const double(*)[3])p->cov_m;
    const double *a = ws->ready ? ws->cw : ws->now, *z = ws->ready ? zero_row : ws->old;
    const double *bt = mon->column4_m[0][0];
    __m256d s4 = _mm256_setzero_pd(), q0 = s4, q1 = s4, q2 = s4;
    __m128d s2, b01, b2x;
    double S, b0, b1, b2, p0, p1, p2;
    int j;
    test_start(p, mask, ws->cw_m, scale, res);
    if (!p->solved) return;
    for (j = 0; j + 1 < N; j += 2, bt += 12) {
        const __m256d v = _mm256_sub_pd(_mm256_loadu_pd(a + 2 * j), _mm256_loadu_pd(z + 2 * j));
        /* {w_j, w_j, w_j+1, w_j+1} */
        const __m256d w = _mm256_permute4x64_pd(_mm256_castpd128_pd256(_mm_loadu_pd(wm + j)), 0x50);
        /* a sensor outside the mask: its terms +0, which leave every sum as it is */
        const __m256d in = _mm256_castsi256_pd(_mm256_loadu_si256((const __m256i *)(const void *)lanes[(mask >> j) & 3u]));
        const __m256d wv = _mm256_and_pd(_mm256_mul_pd(w, v), in);
        s4 = _mm256_add_pd(s4, _mm256_mul_pd(wv, v));
        q0 = _mm256_add_pd(q0, _mm256_mul_pd(wv, _mm256_loadu_pd(bt)));
        q1 = _mm256_add_pd(q1, _mm256_mul_pd(wv, _mm256_loadu_pd(bt + 4)));
        q2 = _mm256_add_pd(q2, _mm256_mul_pd(wv, _mm256_loadu_pd(bt + 8)));
    }
    /* Four lanes to two: {S, S}, {b0, b1}, {b2, b2} pairs */
    s2 = _mm_add_pd(_mm256_castpd256_pd128(s4), _mm256_extractf128_pd(s4, 1));
    b01 = _mm_hadd_pd(_mm_add_pd(_mm256_castpd256_pd128(q0), _mm256_extractf128_pd(q0, 1)),
                      _mm_add_pd(_mm256_castpd256_pd128(q1), _mm256_extractf128_pd(q1, 1)));
    b2x = _mm_add_pd(_mm256_castpd256_pd128(q2), _mm256_extractf128_pd(q2, 1));
    if (j < N && ((mask >> j) & 1u)) { /* an odd last sensor: two lanes */
        const double *c2 = mon->column_m[j][0];
        const __m128d v = _mm_sub_pd(_mm_loadu_pd(a + 2 * j), _mm_loadu_pd(z + 2 * j));
        const __m128d wv = _mm_mul_pd(_mm_load1_pd(wm + j), v);
        const __m128d r0 = _mm_mul_pd(wv, _mm_loadu_pd(c2)), r1 = _mm_mul_pd(wv, _mm_loadu_pd(c2 + 2));
        s2 = _mm_add_pd(s2, _mm_mul_pd(wv, v));
        b01 = _mm_add_pd(b01, _mm_hadd_pd(r0, r1));
        b2x = _mm_add_pd(b2x, _mm_mul_pd(wv, _mm_loadu_pd(c2 + 4)));
    }
    S = _mm_cvtsd_f64(_mm_add_sd(s2, _mm_unpackhi_pd(s2, s2)));
    b0 = _mm_cvtsd_f64(b01);
    b1 = _mm_cvtsd_f64(_mm_unpackhi_pd(b01, b01));
    b2 = _mm_cvtsd_f64(_mm_add_sd(b2x, _mm_unpackhi_pd(b2x, b2x)));
    p0 = P[0][0] * b0 + P[0][1] * b1 + P[0][2] * b2;
    p1 = P[1][0] * b0 + P[1][1] * b1 + P[1][2] * b2;
    p2 = P[2][0] * b0 + P[2][1] * b1 + P[2][2] * b2;
    res->phi[0] = res->phi_m[0] = p0;
    res->phi[1] = res->phi_m[1] = p1;
    res->phi[2] = res->phi_m[2] = p2;
    if (res->dof >= 1 && mon->excluded == 0) {
        const double u = OSP_U;
        const double x2 = (S - (p0 * b0 + p1 * b1 + p2 * b2)) * scale;
        const double bound = 2.0 * u * S * scale * ((N + 4) + p->kappa * (2 * N + 14)) + 4.0 * u * fabs(x2);
        if (T[res->dof] - x2 > 2.0 * bound + 1e-9 * T[res->dof]) {
            res->x2 = x2; /* passes, far below the threshold */
            return;
        }
    }
    /* Near the threshold, above it, or with sensors excluded (whose re-admission reads this
     * test's phi): the SSE2 code's arithmetic (run_win_test_body, its sums in its order), so
     * that phi, the residuals and every t_j have the SSE2 build's bits. This clone's four-lane
     * b differs from that in the last bits, and so would the residuals computed from it: a
     * statistic at its threshold was once decided otherwise (found in review). */
    run_win_test_avx2(mon, ws, mask, scale, T, res);
}
#endif

#if OSP_WIN_SKIP
/* The window test of U without its arithmetic, if the bound carried from its last
 * computation (plus the rows in and out, plus the slack) stays below its threshold: then it
 * passes, and rw says so (x2 = -inf; not a statistic: no t_j, which nothing asks of a
 * passing window without exclusions). Returns 0 (rw untouched) when it must be computed. */
static int window_passes_unseen(osp_monitor *mon, uint32_t U, double root_in, double root_out, double scale,
                                const double *T, test_result *rw)
{
    double s, zb;
    (void)T;
    if (U != mon->bound_mask || !(mon->win_bound < OSP_INF) || mon->excluded != 0) return 0;
    s = z_slack(mon, mon->bound_kappa);
    zb = (mon->win_bound + root_in + root_out + s) * (1.0 + 4.0 * OSP_U);
    /* bound_limit = window T[dof] (1 - 1e-9), dof = 2 |U| - 3 >= 1 (set with the bound) */
    if (!((zb + s) * (zb + s) * (1.0 + 4.0 * OSP_U) <= mon->bound_limit)) return 0;
    mon->win_bound = zb;
    /* What the row's decisions read of a passing window test without exclusions. */
    rw->pat = NULL;
    rw->scale = scale;
    rw->solved = 1;
    rw->dof = mon->bound_dof;
    rw->x2 = -OSP_INF;
    rw->mask = U;
    rw->t_done = 0;
    rw->r_done = 0;
    rw->c = NULL;
    return 1;
}

/* This row's part of later window bounds: its counts' Z under any window pattern (a subset
 * of its sensors, weights at most rho times the row's) is at most sqrt(rho chi2_row) of its
 * test on all its readings; +inf if the row was not tested so (exclusions, unsolved). */
static double row_root(const osp_monitor *mon, const test_result *r, uint32_t key, uint32_t key_valid)
{
    if (mon->excluded != 0 || key != key_valid || !r->solved || r->dof < 1 || !(r->x2 >= 0.0)) return OSP_INF;
    return mon->root_rho * (sqrt(r->x2) * (1.0 + 4.0 * OSP_U) + z_slack(mon, r->pat->kappa));
}
#endif

/* The row test's increment, for the estimator (its P stays valid: the row's pattern is
 * the one fetched last but the window's, and the cache keeps two). */
static void to_solution(const test_result *res, osp_solution *sol)
{
    sol->solved = res->solved;
    sol->cov_rad2 = (const double(*)[3])res->pat->cov_rad2;
    sol->phi_rad[0] = res->phi[0];
    sol->phi_rad[1] = res->phi[1];
    sol->phi_rad[2] = res->phi[2];
}

/* t_j = r_j^T C_j^-1 r_j of a solved test (computed once, when a decision needs it). */
static double test_t(osp_monitor *mon, test_result *res, int j)
{
    const uint32_t bit = (uint32_t)1 << j;
    if (!(res->t_done & bit)) {
        const osp_mreal *ci = pattern_cinv(mon, res->pat, j);
        osp_mreal r0, r1;
        if (!res->r_done) (void)residuals(mon, res, res->pat->win ? mon->weight_win_m : mon->weight_m);
        r0 = res->r[j][0];
        r1 = res->r[j][1];
        res->t[j] = (double)(r0 * (ci[0] * r0 + ci[1] * r1) + r1 * (ci[1] * r0 + ci[2] * r1)) * res->scale;
        res->t_done |= bit;
    }
    return res->t[j];
}

/* ------------------------------------------------------------------ monitor */

int osp_monitor_init(osp_monitor *mon, const osp_layout *lay, const osp_monitor_config *cfg)
{
    int i, j, d, N;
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
    mon->cfg.chi2_threshold[0] = OSP_INF;
    for (i = 0; i < N; i++) {
        int a, k;
        mon->var_count2[i] = 1.0 / lay->weight_per_count2[i];
        mon->weight_m[i] = (osp_mreal)lay->weight_per_count2[i];
        mon->weight2_m[i][0] = mon->weight2_m[i][1] = mon->weight_m[i];
        /* Window sums / sqrt(W): white noise keeps its variance, the rounding errors
         * telescope to the two at the window's ends (monitor.py, "Window noise"). */
        if (cfg->window > 0 && lay->round_var_count2[i] > 0.0) {
            mon->var_win_count2[i] = lay->white_var_count2[i] + 2.0 * lay->round_var_count2[i] / cfg->window;
            mon->win_differs = 1;
        } else {
            mon->var_win_count2[i] = mon->var_count2[i];
        }
        mon->weight_win_m[i] = (osp_mreal)(1.0 / mon->var_win_count2[i]);
        for (a = 0; a < 2; a++)
            for (k = 0; k < 3; k++) {
                const double bak = lay->reading_counts_per_rad[i][a][k];
                mon->reading_m[i][a][k] = mon->column_m[i][k][a] = (osp_mreal)bak;
                mon->win_info_diag[k] += bak * bak / mon->var_win_count2[i];
            }
    }
    /* Redundancy (monitor.redundancy): j is undetectable if the others do not observe all
     * axes; i and j are inseparable if the sensors other than both do not. */
    mon->can_isolate = 2 * N - 3 >= 1;
    for (j = 0; j < N; j++) {
        const uint32_t m = lay->full_mask & ~((uint32_t)1 << j);
        if (!osp_layout_cov(lay, m, NULL)) mon->undetectable |= (uint32_t)1 << j;
        for (i = j + 1; i < N; i++) {
            if (osp_layout_cov(lay, m & ~((uint32_t)1 << i), NULL)) {
                mon->pair_solvable[j] |= (uint32_t)1 << i;
                mon->pair_solvable[i] |= (uint32_t)1 << j;
            } else {
                mon->can_isolate = 0;
            }
        }
    }
    if (mon->undetectable) mon->can_isolate = 0;
    mon->exclusion = mon->can_isolate && cfg->max_excluded > 0;
    mon->inv_window = cfg->window > 0 ? 1.0 / cfg->window : 1.0;
#if OSP_MONITOR_AVX2
    for (i = 0; i < N; i++) {
        int a, k;
        for (k = 0; k < 3; k++)
            for (a = 0; a < 2; a++) mon->column4_m[i / 2][k][2 * (i % 2) + a] = mon->column_m[i][k][a];
    }
    __builtin_cpu_init(); /* also when called from a constructor, before libgcc's own */
    mon->avx2 = __builtin_cpu_supports("avx2") != 0;
#endif
    for (j = 0; j < 3; j++)
        for (i = 0; i < 3; i++) mon->win_info_root[j][i] = sqrt(mon->win_info_diag[j] * mon->win_info_diag[i]);
    {
        double rho = 1.0, wsum = 0.0;
        for (i = 0; i < N; i++) {
            rho = fmax(rho, mon->var_count2[i] / mon->var_win_count2[i]);
            wsum += 1.0 / mon->var_win_count2[i];
        }
        mon->root_rho = sqrt(rho) * (1.0 + 1e-12);
        mon->root_wsum = sqrt(wsum) * (1.0 + 1e-12);
    }
    pattern_setup(mon, lay->full_mask, 0, &mon->full);
    if (mon->win_differs) pattern_setup(mon, lay->full_mask, 1, &mon->full_win);
    for (j = 0; j < N; j++) (void)pattern_cinv(mon, &mon->full, j); /* the fault-onset row's */
    osp_monitor_reset(mon);
    return OSP_OK;
}

/* Doubles of the ring in use: window + 1 slots of 2N. */
static size_t ring_doubles(const osp_monitor *mon)
{
    return mon->cfg.window > 0 ? (size_t)(mon->cfg.window + 1) * 2u * (size_t)mon->layout->n_sensors : 0u;
}

void osp_monitor_reset(osp_monitor *mon)
{
    int i;
    mon->excluded = 0;
    mon->score = 0;
    mon->suspended = 0;
    mon->n_rows = 0;
    mon->ring_pos = 0;
    for (i = 0; i < OSP_MAX_SENSORS; i++) {
        mon->hold[i] = mon->good[i] = 0;
        mon->join_row[i] = (uint64_t)mon->cfg.window; /* rows 1 .. window read: in */
    }
    mon->next_join = (uint64_t)mon->cfg.window;
    mon->win_mask = 0;
    for (i = 0; i <= mon->cfg.window; i++) mon->row_root[i] = OSP_INF;
    mon->win_bound = OSP_INF;
    mon->bound_mask = 0;
    mon->bound_kappa = 0.0;
    mon->cum_max = 0.0;
    mon->slack_unit = 0.0;
    /* Only the slots in use (window + 1 of 2N doubles: a block's start resets it). */
    memset(mon->ring, 0, ring_doubles(mon) * sizeof mon->ring[0]);
}

#if OSP_MONITOR_AVX2
/* monitor_step's validity and running-sum pass (squal NULL, a window) two sensors per
 * operation: the same element-wise operations (and the maximum, which is exact in any
 * order). Returns whether every sensor has a reading. */
static OSP_TARGET_AVX2 int readings_and_sums_avx2(int N, const double *counts, const double *cum, double *now,
                                                  double *c)
{
    const __m256d abs_mask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffffLL));
    const __m256d lim = _mm256_set1_pd(OSP_MAX_COUNT);
    __m256d all = _mm256_castsi256_pd(_mm256_set1_epi64x(-1));
    __m128d all2;
    int j;
    for (j = 0; j + 1 < N; j += 2) {
        const __m256d v = _mm256_loadu_pd(counts + 2 * j);
        const __m256d ok = _mm256_cmp_pd(_mm256_and_pd(v, abs_mask), lim, _CMP_LE_OS);
        const __m256d ok2 = _mm256_and_pd(ok, _mm256_permute_pd(ok, 5)); /* both of each pair */
        const __m256d vz = _mm256_and_pd(v, ok2);
        const __m256d sum = _mm256_add_pd(_mm256_loadu_pd(cum + 2 * j), vz);
        _mm256_storeu_pd(c + 2 * j, vz);
        all = _mm256_and_pd(all, ok2);
        _mm256_storeu_pd(now + 2 * j, sum);
    }
    all2 = _mm_and_pd(_mm256_castpd256_pd128(all), _mm256_extractf128_pd(all, 1));
    if (j < N) { /* an odd last sensor: the SSE2 loop's step */
        const __m128d abs2 = _mm256_castpd256_pd128(abs_mask);
        const __m128d v = _mm_loadu_pd(counts + 2 * j);
        const __m128d ok = _mm_cmple_pd(_mm_and_pd(v, abs2), _mm256_castpd256_pd128(lim));
        const __m128d ok2 = _mm_and_pd(ok, _mm_shuffle_pd(ok, ok, 1));
        const __m128d vz = _mm_and_pd(v, ok2);
        const __m128d sum = _mm_add_pd(_mm_loadu_pd(cum + 2 * j), vz);
        _mm_storeu_pd(c + 2 * j, vz);
        all2 = _mm_and_pd(all2, ok2);
        _mm_storeu_pd(now + 2 * j, sum);
    }
    return _mm_movemask_pd(all2) == 3;
}
#endif

/* osp_monitor_step; also hands the row's solved increment (of dec->used) to the estimator.
 * avx2: compiled into the AVX2 clone (a constant: see OSP_MONITOR_AVX2). */
static OSP_CLONED_INLINE unsigned monitor_step_body(osp_monitor *mon, const double counts[], const double squal[],
                                                    osp_decision *dec, osp_solution *sol, const int avx2)
{
    const osp_layout *lay = mon->layout;
    const osp_monitor_config *cfg = &mon->cfg;
    const double *T = cfg->chi2_threshold;
    const int N = lay->n_sensors, W = cfg->window;
    const double inv_w = mon->inv_window;
    double c[2 * OSP_MAX_SENSORS], cw[2 * OSP_MAX_SENSORS];
    const double *cv = counts; /* the tested counts: counts, or c (readings missing) */
#if OSP_MONITOR_FLOAT
    osp_mreal c_m[2 * OSP_MAX_SENSORS], cw_m[2 * OSP_MAX_SENSORS];
#else
    const osp_mreal *c_m; /* the statistics' precision is the counts' (the window's: cw) */
#endif
    uint32_t key_valid = 0, key_win = 0, key, newly = 0, row_excluded;
    unsigned flags = 0;
    test_result r, rw;
    int j, have_w, tested, slot = 0, out_slot = 0;
    window_src ws;
#if OSP_WIN_SKIP
    double root_in = OSP_INF, root_out = OSP_INF;
#else
    (void)out_slot;
#endif
    (void)avx2; /* the clone's constant (unread in a build without the clone) */
    ws.now = ws.old = NULL;
    ws.cw = cw;
#if OSP_MONITOR_FLOAT
    ws.cw_m = cw_m;
#else
    ws.cw_m = cw;
#endif
    ws.n2 = 2 * N;
    ws.ready = 0;

    /* Readings: finite dx and dy, and surface quality not below the gate. */
#if OSP_MONITOR_SSE2
    if (squal == NULL && W > 0) {
        /* One pass (the common case of a double build): each sensor's validity, its counts
         * zeroed if not a reading, and the window's running sums. Both |dx|, |dy| <=
         * OSP_MAX_COUNT: an ordered compare, false for NaN; the AND with the mask zeroes a
         * non-reading (NaN included), as the scalar code's select. */
        const __m128d abs_mask = _mm_castsi128_pd(_mm_set1_epi64x(0x7fffffffffffffffLL));
        const __m128d lim = _mm_set1_pd(OSP_MAX_COUNT);
        double *now = mon->ring + (size_t)mon->ring_pos * (size_t)(2 * N);
        const double *cum = mon->ring + (size_t)(mon->ring_pos == 0 ? W : mon->ring_pos - 1) * (size_t)(2 * N);
        __m128d big = _mm_set1_pd(mon->cum_max), all = _mm_castsi128_pd(_mm_set1_epi64x(-1));
        int every = 0;
#if OSP_MONITOR_AVX2
        if (avx2) {
            /* No max|cum| (the carried bound's slack): this clone never skips the window test. */
            every = readings_and_sums_avx2(N, counts, cum, now, c);
        } else
#endif
        {
        for (j = 0; j < N; j++) {
            const __m128d v = _mm_loadu_pd(counts + 2 * j);
            const __m128d ok = _mm_cmple_pd(_mm_and_pd(v, abs_mask), lim);
            const __m128d ok2 = _mm_and_pd(ok, _mm_shuffle_pd(ok, ok, 1)); /* both of the pair */
            const __m128d vz = _mm_and_pd(v, ok2);
            const __m128d sum = _mm_add_pd(_mm_loadu_pd(cum + 2 * j), vz);
            _mm_storeu_pd(c + 2 * j, vz);
            all = _mm_and_pd(all, ok2);
            _mm_storeu_pd(now + 2 * j, sum);
            big = _mm_max_pd(big, _mm_and_pd(sum, abs_mask));
        }
        mon->cum_max = _mm_cvtsd_f64(_mm_max_sd(big, _mm_unpackhi_pd(big, big))); /* no NaN: non-readings are 0 */
        every = _mm_movemask_pd(all) == 3;
#if OSP_WIN_SKIP
        mon->slack_unit = 2048.0 * OSP_U * mon->cum_max * mon->root_wsum;
#endif
        }
        if (every) {
            key_valid = lay->full_mask;
        } else { /* the bits sensor by sensor only when a reading is missing */
            for (j = 0; j < N; j++) {
                const __m128d ok = _mm_cmple_pd(_mm_and_pd(_mm_loadu_pd(counts + 2 * j), abs_mask), lim);
                key_valid |= (uint32_t)(_mm_movemask_pd(ok) == 3) << j;
            }
        }
        cv = c;
    } else
#endif
    {
#if OSP_MONITOR_SSE2
        const __m128d abs_mask = _mm_castsi128_pd(_mm_set1_epi64x(0x7fffffffffffffffLL));
        const __m128d lim = _mm_set1_pd(OSP_MAX_COUNT);
        for (j = 0; j < N; j++) {
            const int m = _mm_movemask_pd(_mm_cmple_pd(_mm_and_pd(_mm_loadu_pd(counts + 2 * j), abs_mask), lim));
            key_valid |= (uint32_t)(m == 3) << j;
        }
#else
        for (j = 0; j < N; j++) {
            const double a = counts[2 * j], b = counts[2 * j + 1];
            /* & not &&: no branch per reading (both compare false for NaN). */
            const int ok = (fabs(a) <= OSP_MAX_COUNT) & (fabs(b) <= OSP_MAX_COUNT);
            key_valid |= (uint32_t)ok << j;
        }
#endif
        if (squal != NULL)
            for (j = 0; j < N; j++)
                if (squal[j] < cfg->min_squal) key_valid &= ~((uint32_t)1 << j); /* NaN squal: not gated */
        /* The counts as tested: the caller's own when all are readings (no copy), else a
         * copy with the non-readings zeroed (they must not enter the running sums). */
        if (key_valid != lay->full_mask) {
            for (j = 0; j < N; j++) {
                const int ok = (key_valid >> j) & 1u;
                c[2 * j] = ok ? counts[2 * j] : 0.0;
                c[2 * j + 1] = ok ? counts[2 * j + 1] : 0.0;
            }
            cv = c;
        }
        /* The running sums (the reference's cumsum); the window sums are their differences
         * (window_sums). */
        if (W > 0) {
            double *now = mon->ring + (size_t)mon->ring_pos * (size_t)(2 * N);
            const double *cum = mon->ring + (size_t)(mon->ring_pos == 0 ? W : mon->ring_pos - 1) * (size_t)(2 * N);
#if OSP_WIN_SKIP
            double big = mon->cum_max;
#endif
            for (j = 0; j < 2 * N; j++) {
                const double s = cum[j] + cv[j];
                now[j] = s;
#if OSP_WIN_SKIP
                if (fabs(s) > big) big = fabs(s);
#endif
            }
#if OSP_WIN_SKIP
            mon->cum_max = big;
            mon->slack_unit = 2048.0 * OSP_U * big * mon->root_wsum;
#endif
        }
    }
    if (W > 0) {
        /* A sensor joins the window test once it read W rows in a row: at row join_row
         * (its last row without a reading + W). Kept as events, so a clean row costs two
         * compares: a miss sets its sensor's join_row, and only at next_join (the earliest
         * pending) are the sensors outside the window looked at. */
        const uint64_t n = mon->n_rows + 1; /* this row, counted from 1 */
        const uint32_t miss = lay->full_mask & ~key_valid;
        uint32_t m;
        slot = mon->ring_pos;
        out_slot = slot == W ? 0 : slot + 1; /* the row leaving the window */
        mon->ring_pos = out_slot;
        ws.now = mon->ring + (size_t)slot * (size_t)(2 * N);
        ws.old = mon->ring + (size_t)out_slot * (size_t)(2 * N);
        if (miss) {
            for (m = miss; m; m &= m - 1u) mon->join_row[lowest_bit(m)] = n + (uint64_t)W;
            mon->win_mask &= key_valid;
            if (n + (uint64_t)W < mon->next_join) mon->next_join = n + (uint64_t)W;
        }
        if (n >= mon->next_join) {
            uint64_t next = UINT64_MAX;
            for (m = lay->full_mask & ~mon->win_mask; m; m &= m - 1u) {
                j = lowest_bit(m);
                if (n >= mon->join_row[j])
                    mon->win_mask |= (uint32_t)1 << j; /* not a miss now: it read rows join_row - W + 1 .. n */
                else if (mon->join_row[j] < next)
                    next = mon->join_row[j];
            }
            mon->next_join = next;
        }
        key_win = mon->win_mask;
    }
#if OSP_MONITOR_FLOAT
    for (j = 0; j < 2 * N; j++) c_m[j] = (osp_mreal)cv[j];
#else
    c_m = cv;
#endif
    mon->n_rows++;

    if (!mon->exclusion || mon->suspended) {
        /* Too little redundancy to isolate (or max_excluded = 0): detect and flag only. */
        int fail_row, fail_win = 0;
        run_row_test(mon, cv, c_m, key_valid, &r, avx2);
        if (r.solved && r.dof < 1) flags |= OSP_FLAG_UNMONITORED;
        fail_row = r.solved && r.dof >= 1 && r.x2 > T[r.dof];
        if (W > 0) {
#if OSP_WIN_SKIP
            if (avx2) {
                if (key_win) win_test_all_avx2(mon, &ws, key_win, inv_w, T, &rw);
            } else {
                root_in = row_root(mon, &r, key_valid, key_valid);
                root_out = mon->row_root[out_slot];
                mon->row_root[slot] = root_in;
                if (key_win && !window_passes_unseen(mon, key_win, root_in, root_out, inv_w, T, &rw))
                    run_win_test(mon, &ws, key_win, inv_w, T, &rw);
            }
#else
            if (key_win) run_win_test(mon, &ws, key_win, inv_w, T, &rw);
#endif
            if (key_win) fail_win = rw.solved && rw.dof >= 1 && rw.x2 > T[rw.dof];
#if OSP_WIN_SKIP
            else
                mon->win_bound = OSP_INF; /* a row without the test breaks the bound's chain */
#endif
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
        to_solution(&r, sol);
        return flags;
    }

    /* Monitor.step, line by line. */
    key = key_valid & ~mon->excluded;
    run_row_test(mon, cv, c_m, key, &r, avx2);
    have_w = key_win != 0;
#if OSP_WIN_SKIP
    if (avx2) {
        if (have_w) win_test_all_avx2(mon, &ws, key & key_win, inv_w, T, &rw);
    } else {
        if (W > 0) {
            root_in = row_root(mon, &r, key, key_valid);
            root_out = mon->row_root[out_slot];
            mon->row_root[slot] = root_in;
        }
        if (!have_w) mon->win_bound = OSP_INF; /* a row without the test breaks the bound's chain */
        if (have_w && !window_passes_unseen(mon, key & key_win, root_in, root_out, inv_w, T, &rw))
            run_win_test(mon, &ws, key & key_win, inv_w, T, &rw);
    }
#else
    if (have_w) run_win_test(mon, &ws, key & key_win, inv_w, T, &rw);
#endif
    tested = r.solved && r.dof >= 1;
    if (!r.solved) {
        /* unsolvable: nothing to test, the estimator flags the row */
    } else if (r.dof < 1) {
        flags |= OSP_FLAG_UNMONITORED;
    } else {
        for (;;) {
            const int fail_row = r.x2 > T[r.dof];
            const int fail_win = have_w && rw.solved && rw.dof >= 1 && rw.x2 > T[rw.dof];
            test_result *src = fail_row ? &r : &rw;
            uint32_t iso, key2;
            double best = -OSP_INF;
            int jbest = -1;
            test_result r2;
            if (!(fail_row || fail_win)) break;
            flags |= fail_row ? OSP_FLAG_ALARM : (OSP_FLAG_ALARM | OSP_FLAG_SLOW);
            /* Leave-one-out: the isolable sensor whose exclusion lowers the failing
             * statistic most (the first of equal ones, as numpy.argmax). */
            iso = pattern_isolable(mon, src->pat);
            if (src == &rw) need_window_sums(&ws); /* its t_j read its residuals */
            for (j = 0; j < N; j++)
                if (((iso >> j) & 1u) && test_t(mon, src, j) > best) {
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
            run_row_test(mon, cv, c_m, key2, &r2, avx2);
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
            if (have_w) run_win_test(mon, &ws, key & key_win, inv_w, T, &rw);
        }
    }
    row_excluded = mon->excluded;
    /* Re-admission bookkeeping for the sensors excluded before this row: judged by their
     * prediction error from the sensors in use, in this row and over the window. */
    for (j = 0; j < N && (row_excluded & ~newly) >> j; j++) {
        const uint32_t bit = (uint32_t)1 << j;
        if (!(row_excluded & bit) || (newly & bit)) continue;
        if ((key_valid & bit) && r.solved) {
            const double tj = test_t(mon, &r, j);
            double twj = OSP_NAN;
            if (have_w && rw.solved && (key_win & bit)) {
                need_window_sums(&ws);
                twj = test_t(mon, &rw, j);
            }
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
    to_solution(&r, sol);
    return flags;
}

#undef run_win_test

static unsigned monitor_step_sse2(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec,
                                  osp_solution *sol)
{
    return monitor_step_body(mon, counts, squal, dec, sol, 0);
}

#if OSP_MONITOR_AVX2
static OSP_TARGET_AVX2 unsigned monitor_step_avx2(osp_monitor *mon, const double counts[], const double squal[],
                                                  osp_decision *dec, osp_solution *sol)
{
    return monitor_step_body(mon, counts, squal, dec, sol, 1);
}
#endif

/* The clone this CPU runs (chosen once, by osp_monitor_init). */
static inline unsigned monitor_step(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec,
                                    osp_solution *sol)
{
#if OSP_MONITOR_AVX2
    if (mon->avx2) return monitor_step_avx2(mon, counts, squal, dec, sol);
#endif
    return monitor_step_sse2(mon, counts, squal, dec, sol);
}

unsigned osp_monitor_step(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec)
{
    osp_solution sol;
    return monitor_step(mon, counts, squal, dec, &sol);
}

unsigned osp_update_monitored(osp_estimator *est, osp_monitor *mon, const double counts[], const double squal[],
                              osp_sample *out, osp_decision *dec)
{
    osp_decision d_s;
    osp_sample o_s;
    osp_decision *d = dec != NULL ? dec : &d_s;
    osp_sample *o = out != NULL ? out : &o_s;
    osp_solution sol;
    unsigned f;
    monitor_step(mon, counts, squal, d, &sol);
    f = osp_update_solved(est, counts, d->used, &sol, o);
    /* A sample whose residual test still fails is no neighbour for the coning correction. */
    if (d->flags & OSP_FLAG_UNRESOLVED) osp_estimator_restart_coning(est);
    if (f & OSP_FLAG_PENDING) {
        est->fold_flags |= d->flags; /* the output interval carries its samples' decisions */
        return f;
    }
    o->flags |= d->flags;
    return o->flags;
}

size_t osp_run_monitored(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                         double *quat, double *euler_deg, double *phi_rad, double *cov_c_rad2,
                         double *sigma_euler_deg, int64_t *n_used, int64_t *flags, double *chi2, int64_t *chi2_dof,
                         int64_t *excluded)
{
    const size_t stride = 2 * (size_t)est->layout->n_sensors, N = (size_t)est->layout->n_sensors;
    size_t r = 0, unsolved = 0, w;
    osp_sample o;
    osp_decision d;
    if (!est->with_cov) cov_c_rad2 = sigma_euler_deg = NULL;
    if (est->decimate <= 1) {
        /* One output row per input row: osp_update_monitored's arithmetic with the outputs
         * written in place (no osp_sample in between); est->with_euler as there. */
        const int euler = est->with_euler;
        const uint32_t full = est->layout->full_mask;
        double q_s[4], e_s[3], p_s[3];
        osp_solution sol;
        for (w = 0; w < n; w++) {
            const double *cr = counts + w * stride;
            double *e = euler && euler_deg ? euler_deg + 3 * w : e_s;
            double *sg = euler ? (sigma_euler_deg ? sigma_euler_deg + 3 * w : NULL) : NULL;
            unsigned f;
            monitor_step(mon, cr, squal ? squal + w * N : NULL, &d, &sol);
            f = osp_internal_step(est, cr, d.used, &sol, euler && euler_deg != NULL, quat ? quat + 4 * w : q_s, e,
                                  phi_rad ? phi_rad + 3 * w : p_s, cov_c_rad2 ? cov_c_rad2 + 9 * w : NULL, sg);
            if (d.flags & OSP_FLAG_UNRESOLVED) osp_estimator_restart_coning(est);
            f |= d.flags;
            if (!euler) {
                if (euler_deg) euler_deg[3 * w] = euler_deg[3 * w + 1] = euler_deg[3 * w + 2] = OSP_NAN;
                if (sigma_euler_deg)
                    sigma_euler_deg[3 * w] = sigma_euler_deg[3 * w + 1] = sigma_euler_deg[3 * w + 2] = OSP_NAN;
            }
            if (n_used) n_used[w] = osp_popcount32(d.used & full);
            if (flags) flags[w] = (int64_t)f;
            if (chi2) chi2[w] = d.chi2;
            if (chi2_dof) chi2_dof[w] = d.dof;
            if (excluded) excluded[w] = (int64_t)d.excluded;
            unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
        }
        return unsolved;
    }
    for (w = 0; w < n; w++) {
        const unsigned f = osp_update_monitored(est, mon, counts + w * stride, squal ? squal + w * N : NULL, &o, &d);
        if (f & OSP_FLAG_PENDING) continue; /* decimating: one row per output interval */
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
        r++;
    }
    return unsolved;
}

/* monitor_step for the blocked batch's own pass (osp_batch.c osp_block_local), which then
 * steps the estimator itself as osp_run_monitored does (osp_internal.h). */
unsigned osp_internal_monitor_step(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec,
                                   osp_solution *sol)
{
    return monitor_step(mon, counts, squal, dec, sol);
}
