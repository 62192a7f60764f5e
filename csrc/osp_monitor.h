/**
 * @file osp_monitor.h
 * @brief optosphere integrity monitor: detect, isolate and exclude faulty sensors, per sample.
 *
 * The C port of the NumPy reference `src/optosphere/monitor.py` (read its module docstring
 * for the method); it makes the same decisions row by row. Same rules as optosphere.h:
 * C99, no heap, no globals, caller-owned structs, prefix `osp_`, units in names.
 *
 * Per sample, for the k sensors U in use (a reading, surface quality >= min_squal, not
 * excluded):
 *
 *     chi2 = sum_{i in U} |c_i - B_i phi|^2 / sigma_i^2      ~ chi-square, 2k - 3 dof
 *     t_j  = r_j^T C_j^-1 r_j, C_j = sigma_j^2 I -/+ B_j P B_j^T   (j used / not used)
 *
 * (counts c_i, B_i counts/rad, sigma_i^2 = 1 / weight_per_count2 count^2, P the increment
 * covariance in rad^2; the window test uses the window sums' own variances, white +
 * 1/(6 window) for a whole-count sensor, and their own P). If chi2 > T[2k - 3] (an alarm),
 * the isolable sensor with the
 * largest t_j is excluded and the test repeated (greedy leave-one-out, at most
 * max_excluded sensors out at once). The same test runs on the window: the sums of the
 * last `window` rows' counts over sqrt(window), for sensors that read all of those rows.
 * An excluded sensor is judged every row by its prediction statistic t_j (and the
 * window's): above fault_threshold_2dof it is faulty again (hold = hold_off, good = 0);
 * at most consistent_threshold_2dof counts as consistent (good += 1), else good = 0;
 * hold counts down every row; it is re-admitted from the next row when hold == 0 and
 * good >= readmit_after. A row without the window's verdict for the sensor (it has not read
 * all of the last `window` rows) is judged by the row alone. A test (row or window) that
 * still fails after the allowed exclusions sets UNRESOLVED; persistent UNRESOLVED rows
 * suspend exclusion (osp_monitor_config.mismatch_rows).
 *
 * Use per sample (see examples/firmware/attitude.c):
 * @code
 *   static osp_monitor mon;             // 11 KB for -DOSP_MAX_SENSORS=8 (21 KB for 16)
 *   osp_monitor_config cfg;
 *   osp_monitor_config_init(&cfg, 1e-4, 1e-3);   // thresholds computed on the target
 *   osp_monitor_init(&mon, &layout, &cfg);
 *   for (;;) {
 *       read_sensors(counts);                     // NaN: no reading
 *       osp_update_monitored(&est, &mon, counts, NULL, &out, &dec);
 *       // dec.used: sensors the attitude was solved from; dec.excluded, dec.chi2, out.flags
 *   }
 * @endcode
 *
 * Bounded time and memory: without an alarm a row costs the row test (the increment's solve,
 * which the estimator then chains, and the weighted residuals) and the window test (its
 * sums are running differences); t_j and C_j^-1 are formed only for the sensors a decision
 * needs (isolation after an alarm, excluded sensors' re-admission). With faults at most
 * (max_excluded + 1) re-tests, each of which may set up a pattern (one 3x3 LDL^T; C_j^-1 on
 * demand, a 2x2 each), all in the struct's fixed-size pattern cache. docs/c-core.md gives
 * the instruction counts on a Cortex-M4F and M7.
 */
#ifndef OSP_MONITOR_H
#define OSP_MONITOR_H

#include "optosphere.h"

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Longest window test, rows (the window ring buffer holds one more row than this of 2 *
 * OSP_MAX_SENSORS doubles: 8 * 2 * OSP_MAX_SENSORS * (OSP_MONITOR_MAX_WINDOW + 1) bytes,
 * 16.3 KB with the defaults 16 sensors and 64 rows; 8.1 KB with -DOSP_MAX_SENSORS=8).
 * Define it identically for every translation unit. The Python extension uses 256.
 */
#ifndef OSP_MONITOR_MAX_WINDOW
#define OSP_MONITOR_MAX_WINDOW 64
#endif
#if OSP_MONITOR_MAX_WINDOW < 1
#error "OSP_MONITOR_MAX_WINDOW must be at least 1"
#endif

/**
 * Precision of the monitor's test statistics (chi2, t_j, the window's own solve); the
 * attitude and its increment are double in every build. 1: float, the default where the
 * FPU has single precision only (Cortex-M4F: a double operation is ~60 emulated
 * instructions, a float one 1-3). Decisions then equal the double build's except for a
 * statistic within its float error of a threshold: relative ~1e-7 * |counts| / sigma
 * (docs/c-core.md states the bound and its measurement). 0: double (every other build).
 */
#ifndef OSP_MONITOR_FLOAT
#define OSP_MONITOR_FLOAT OSP_SP_FPU
#endif
#if OSP_MONITOR_FLOAT
typedef float osp_mreal;
#else
typedef double osp_mreal;
#endif

/**
 * The window test's fast path (1, the default of double builds): its statistic as
 * (S - b^T P b) / W with a rounding bound (the residuals only near the threshold), and the
 * test skipped in rows where a bound carried from its last computation shows it passes
 * (the AVX2 clone of x86-64 GNU C builds off Windows and macOS computes the short form in every
 * row instead, and takes only a pass far below the threshold from its own sums: cheaper there).
 * Every decision is that of computing the residuals in every row (0, the float builds'
 * default, where the bounds would be too loose to pay): tests/test_c_core.py builds both
 * and compares them row by row.
 */
#ifndef OSP_MONITOR_FAST_WINDOW
#define OSP_MONITOR_FAST_WINDOW (!OSP_MONITOR_FLOAT)
#endif
#if OSP_MONITOR_FAST_WINDOW && OSP_MONITOR_FLOAT
#error "OSP_MONITOR_FAST_WINDOW needs double statistics (OSP_MONITOR_FLOAT 0)"
#endif

/** Patterns (sets of used sensors) whose test matrices are kept, besides the full one.
 *  Each costs (12 + 3 N) doubles; a fault needs about 2 + 2 * max_excluded. */
#ifndef OSP_MONITOR_CACHE
#define OSP_MONITOR_CACHE 8
#endif
/** Slots searched per lookup: the cache is split into sets of this many, chosen by a hash
 *  of the pattern (default: one set, up to 8 slots; 8 beyond). */
#ifndef OSP_MONITOR_CACHE_WAYS
#define OSP_MONITOR_CACHE_WAYS (OSP_MONITOR_CACHE <= 8 ? OSP_MONITOR_CACHE : 8)
#endif

/** Flag bits of a monitored sample (osp_decision.flags, merged into osp_sample.flags);
 *  the same values as optosphere.monitor.FLAG_*. */
#define OSP_FLAG_ALARM 2u       /**< a residual test failed on the sensors in use at the row's start */
#define OSP_FLAG_UNRESOLVED 4u  /**< the row's own test still fails after the allowed exclusions */
#define OSP_FLAG_UNMONITORED 8u /**< too few sensors for a test (2k - 3 < 1) */
#define OSP_FLAG_SLOW 16u       /**< (with ALARM) the window test raised the alarm */

/** Settings, thresholds included (chi-square quantiles are not computed per row). */
typedef struct osp_monitor_config {
    /** chi2_threshold[d]: the test's threshold for d degrees of freedom,
     *  chi2.isf(p_false_alarm, d), for d = 1 .. 2N - 3 (index 0 unused). */
    double chi2_threshold[2 * OSP_MAX_SENSORS];
    /** An excluded sensor whose 2-dof statistic exceeds this is faulty again:
     *  chi2.isf(p_false_alarm, 2). */
    double fault_threshold_2dof;
    /** ... and at most this is a consistent sample: chi2.isf(p_consistent, 2). */
    double consistent_threshold_2dof;
    int hold_off;      /**< samples an excluded sensor stays out after its last fault evidence (>= 0) */
    int readmit_after; /**< consecutive consistent samples before re-admission (>= 0) */
    int max_excluded;  /**< most sensors excluded at once (>= 0; 0: detect and flag only) */
    int window;        /**< rows of the window test, 0 (off) .. OSP_MONITOR_MAX_WINDOW */
    /** Readings with surface quality below this count as no reading; -INFINITY (or NaN):
     *  no gate. A NaN squal value is "not logged" and never gated. */
    double min_squal;
    /** Suspension (monitor.py notes, step 4): a score rises by one per row left UNRESOLVED
     *  after the allowed exclusions and falls by one per tested row that is not; at
     *  mismatch_rows exclusion is suspended (every sensor re-admitted, failures flagged
     *  ALARM | UNRESOLVED) until the score, falling by one per passing row, is back at 0.
     *  0: never suspend. Default 50. */
    int mismatch_rows;
} osp_monitor_config;

/** One pattern's test matrices (internal; in the monitor's cache). */
typedef struct osp_monitor_pattern {
    uint32_t mask;     /**< used sensors */
    int win;           /**< tests window sums (with their variances) rather than rows */
    int solved;        /**< observes all three axes */
    int dof;           /**< 2k - 3 */
    int isolable_done; /**< isolable computed */
    uint32_t isolable; /**< used sensors whose exclusion leaves an observable set with dof >= 1 */
    uint32_t cinv_done; /**< sensors whose cinv_per_count2 is computed (on demand: only a
                             t_j that a decision needs is ever formed) */
    double cov_rad2[3][3]; /**< P = (B^T W B)^-1 */
    osp_mreal cov_m[3][3]; /**< P in the statistics' precision (the window's solve) */
    /** sum_jk |P_jk| sqrt(D_j D_k), D the window weights' information diagonal of all
     *  sensors: bounds the rounding of the window statistic's short form (double builds). */
    double kappa;
#if OSP_SP_FPU
    int64_t fixed_max_sum; /**< sum |counts| up to which B^T W c in fixed point keeps phi within 1e-9 rad */
#endif
    /** C_j^-1 (pseudo-inverse, rcond 1e-9), 1/count^2, upper triangle {00, 01, 11} */
    osp_mreal cinv_per_count2[OSP_MAX_SENSORS][3];
} osp_monitor_pattern;

/** The monitor of one layout: settings and the state between rows. Refers to (does not
 *  copy) its layout, which must outlive it. */
typedef struct osp_monitor {
    const osp_layout *layout;
    osp_monitor_config cfg;
    /** Redundancy of the layout (as optosphere.monitor.redundancy): sensors whose fault
     *  the others cannot see (they do not observe all axes without it), and whether every
     *  pair's faults can be told apart. */
    uint32_t undetectable;
    /** Bit i of pair_solvable[j]: all sensors but i and j observe the three axes (so j is
     *  isolable once i is out): the isolation candidates of a pattern with one sensor
     *  missing, without a solve at run time. */
    uint32_t pair_solvable[OSP_MAX_SENSORS];
    int can_isolate;
    int exclusion; /**< can_isolate and max_excluded > 0: excludes; else detects and flags */
    double var_count2[OSP_MAX_SENSORS]; /**< sigma_i^2 of one reading, count^2 */
    /** Variance of a window sum over sqrt(window), count^2: white + 2 round_var / window
     *  for a whole-count sensor (the rounding errors of a sum telescope), else var_count2;
     *  and its inverse in osp_mreal. */
    double var_win_count2[OSP_MAX_SENSORS];
    osp_mreal weight_win_m[OSP_MAX_SENSORS];
    int win_differs; /**< the window needs its own patterns (a sensor rounds, window > 0) */
    osp_mreal reading_m[OSP_MAX_SENSORS][2][3]; /**< the layout's B_i, in osp_mreal */
    osp_mreal column_m[OSP_MAX_SENSORS][3][2];  /**< B_i's columns (B_i^T): the residuals' layout */
    double win_info_diag[3]; /**< sum_i w_win_i |B_i e_k|^2 over all sensors (kappa's D) */
    double win_info_root[3][3]; /**< sqrt(D_j D_k), for each pattern's kappa */
    osp_mreal weight_m[OSP_MAX_SENSORS];        /**< the layout's w_i, in osp_mreal */
    osp_mreal weight2_m[OSP_MAX_SENSORS][2];    /**< {w_i, w_i}: one load per sensor in the residuals' SIMD loop */
    double inv_window;          /**< 1 / cfg.window (1 without the window test) */
    int avx2;                   /**< the per-row path's AVX2 clone runs (x86-64 GNU C builds off Windows and macOS, whose CPU has it) */
#if (defined(__x86_64__) || defined(_M_X64)) && !OSP_MONITOR_FLOAT
    /** column_m of sensor pairs {2p, 2p + 1}: [p][k] = {B_2p e_k (dx, dy), B_2p+1 e_k}, the
     *  AVX2 clone's residual loads (read by x86-64 GNU C builds off Windows and macOS; in every
     *  x86-64 double build, so that the struct's layout does not depend on the compiler) */
    double column4_m[(OSP_MAX_SENSORS + 1) / 2][3][4];
#endif
    /* state */
    uint32_t excluded;          /**< sensors out */
    int hold[OSP_MAX_SENSORS];  /**< rows left of hold-off */
    int good[OSP_MAX_SENSORS];  /**< consecutive consistent rows */
    int score;                  /**< suspension score, 0 .. mismatch_rows */
    int suspended;              /**< exclusion suspended (cfg.mismatch_rows reached) */
    uint64_t n_rows;            /**< rows since init/reset */
    /** Row (counted from 1 since init/reset) from which sensor i is in the window test if
     *  it reads every row until then: its last row without a reading + window. */
    uint64_t join_row[OSP_MAX_SENSORS];
    uint64_t next_join;         /**< the earliest join_row of a sensor outside win_mask */
    uint32_t win_mask;          /**< sensors that read each of the last `window` rows (in the window test) */
    int ring_pos;
    /** The running sums of the counts (0 for no reading) after each of the last `window` + 1
     *  rows, the latest in slot ring_pos - 1: the window sum is the latest minus the one
     *  in slot ring_pos (exact for whole counts up to 2^53), which the next row overwrites,
     *  so the sums are only formed in rows whose window test is computed. Slot k is
     *  ring[2 N k .. 2 N k + 2 N - 1] (N the layout's sensors): the slots used lie
     *  together (an OSP_MAX_SENSORS stride maps them onto a few L1 cache sets), and
     *  osp_monitor_reset and a block's copy (osp_batch.c) touch only those. */
    double ring[(OSP_MONITOR_MAX_WINDOW + 1) * 2 * OSP_MAX_SENSORS];
    /** The window test without its arithmetic (double builds): Z = sqrt(W chi2) of the
     *  window sums is a seminorm of them, and the sums change by one row in and one row out,
     *  so Z <= Z_before + |row in| + |row out| (each row's part bounded by its own row
     *  statistic, sqrt(rho chi2_row)). While that bound stays below the threshold the test
     *  passes without being computed; rounding is covered by a slack (see monitor_step). */
    double row_root[OSP_MONITOR_MAX_WINDOW + 1]; /**< per ring slot: that row's bound, +inf if none */
    double win_bound;     /**< bound of Z of the window pattern bound_mask, +inf: none */
    uint32_t bound_mask;  /**< the window pattern of win_bound */
    double bound_kappa;   /**< its pattern's kappa */
    double bound_limit;   /**< its test's threshold in units of Z^2: window * chi2_threshold[dof] * (1 - 1e-9) */
    int bound_dof;        /**< its dof */
    double cum_max;       /**< largest |running sum| so far (the rounding slack's scale) */
    double slack_unit;    /**< 2048 u cum_max root_wsum: z_slack's part that changes by row, formed once a row */
    double root_rho;      /**< sqrt(max_i w_win_i / w_i) */
    double root_wsum;     /**< sqrt(sum_i w_win_i) */
    osp_monitor_pattern full; /**< the pattern of all sensors */
    osp_monitor_pattern full_win; /**< ... for window sums (if win_differs) */
    /* The pattern cache last (osp_batch.c copies a monitor without it: its patterns are
     * functions of the layout and settings only, so never change a decision). Its tags
     * apart from the patterns: a lookup reads one or two cache lines, not one per slot,
     * and emptying it writes 1.5 KB. */
    uint64_t clock;
    int last_slot[2]; /**< cache slot of the row (0) and window (1) pattern fetched last */
    uint64_t cache_stamp[OSP_MONITOR_CACHE]; /**< slot's last use (replacement), 0: empty; 64 bits: never wraps */
    uint64_t cache_key[OSP_MONITOR_CACHE];   /**< slot's pattern: mask | win << 32 */
    osp_monitor_pattern cache[OSP_MONITOR_CACHE];
} osp_monitor;

/** What the monitor decided for one row. */
typedef struct osp_decision {
    uint32_t used;     /**< sensors to solve the increment from (reading, gate, not excluded) */
    uint32_t excluded; /**< sensors excluded by the monitor in this row */
    double chi2;       /**< residual statistic of `used` (NaN if unobservable) */
    int dof;           /**< its degrees of freedom, 2k - 3 (0 if unobservable) */
    unsigned flags;    /**< OSP_FLAG_ALARM, _UNRESOLVED, _UNMONITORED, _SLOW */
} osp_decision;

/**
 * Upper quantile of the chi-square law: x with P(X > x) = p for `dof` degrees of freedom
 * (scipy.stats.chi2.isf(p, dof)), to ~1e-13 relative for any p in (0, 1) (measured against
 * scipy for p from 1e-300 to 1 - 1e-10 and dof 1 .. 10001). Re-entrant (no lgamma: it
 * writes libm's global signgam). Newton's method, ~0.4 us per quantile on a PC; for
 * thresholds at set-up, not for the per-sample path.
 * @return NaN for p outside (0, 1) or dof < 1.
 */
double osp_chi2_isf(double p, int dof);

/**
 * Defaults of optosphere.MonitorConfig with the thresholds computed by osp_chi2_isf():
 * hold_off 50, readmit_after 25, max_excluded 2, window min(50, OSP_MONITOR_MAX_WINDOW),
 * no squal gate, mismatch_rows 50.
 * @return OSP_OK, or OSP_EINVAL for p outside (0, 1).
 */
int osp_monitor_config_init(osp_monitor_config *cfg, double p_false_alarm, double p_consistent);

/**
 * Set up a monitor for `lay` (copies cfg): the full pattern's test matrices, the layout's
 * redundancy, the empty state.
 * @return OSP_OK; OSP_EINVAL for negative counts, window > OSP_MONITOR_MAX_WINDOW, or
 *         thresholds that are not positive (NaN) for a dof the layout uses.
 */
int osp_monitor_init(osp_monitor *mon, const osp_layout *lay, const osp_monitor_config *cfg);

/** Back to the state after init: nothing excluded, empty window. */
void osp_monitor_reset(osp_monitor *mon);

/**
 * Monitor one row. A sensor has a reading unless its dx or dy is not finite (as
 * osp_update) or its squal is below cfg.min_squal.
 * @param counts 2N counts of the row
 * @param squal  N surface-quality values, or NULL (no gate)
 * @param dec    the decision (required)
 * @return dec->flags
 */
unsigned osp_monitor_step(osp_monitor *mon, const double counts[], const double squal[], osp_decision *dec);

/**
 * Monitor one row, then estimate it from the sensors the monitor kept
 * (osp_update_masked with mask dec->used); out->flags holds both the estimator's and the
 * monitor's bits. dec and out may be NULL.
 * @return out->flags
 */
unsigned osp_update_monitored(osp_estimator *est, osp_monitor *mon, const double counts[], const double squal[],
                              osp_sample *out, osp_decision *dec);

/**
 * n rows of osp_update_monitored(). squal is n * N values or NULL; every output may be
 * NULL (shapes as osp_run(); chi2, chi2_dof and excluded n each; flags merged). With
 * decimation one row per output interval, its chi2, chi2_dof and excluded those of the
 * interval's last sample, its flags those of all its samples.
 * @return number of unsolved samples
 */
size_t osp_run_monitored(osp_estimator *est, osp_monitor *mon, size_t n, const double *counts, const double *squal,
                         double *quat, double *euler_deg, double *phi_rad, double *cov_c_rad2,
                         double *sigma_euler_deg, int64_t *n_used, int64_t *flags, double *chi2, int64_t *chi2_dof,
                         int64_t *excluded);

#ifdef __cplusplus
}
#endif

#endif /* OSP_MONITOR_H */
