/**
 * @file optosphere.h
 * @brief optosphere C99 core: shell attitude from optical displacement sensors.
 *
 * The real-time path of the optosphere toolkit, for firmware and for the Python package
 * (which compiles these very sources into `optosphere._core`).
 *
 * Rules of this library
 * - C99, no heap, no globals, no I/O: every state lives in a struct the caller owns
 *   (on the stack, static, wherever). Functions are re-entrant; one struct must not be
 *   used by two threads at once.
 * - One name prefix: `osp_` / `OSP_`.
 * - Conventions are those of the project's docs/conventions.md:
 *   - Frame C is fixed to the sphere that carries the sensors, frame S to the shell.
 *   - Quaternions are `double q[4] = {w, x, y, z}` (scalar first), Hamilton product,
 *     `v_C = q (x) v_S (x) q*`. Output quaternions have `w >= 0`.
 *   - The increment of interval n is the rotation vector `phi_n` (rad, in C), and the
 *     attitude follows `q_n = q(phi_n) (x) q_(n-1)` (paper eq. 13-15 as in docs/conventions.md §1).
 *   - Euler angles are Z-Y-X, `R = Rz(psi_z) Ry(psi_y) Rx(psi_x)`, in degrees, ordered
 *     `{psi_z, psi_y, psi_x}`; psi_z, psi_x in (-180, 180], psi_y in [-90, 90].
 *   - Counts of sensor i over one interval are `counts[2*i + 0]` (dx) and
 *     `counts[2*i + 1]` (dy): the (N, 2) row of a log, in C order.
 * - Units are in names: `_mm`, `_rad`, `_deg`, `_rad2` (rad^2), `per_count`, ...
 *
 * Typical use (see examples/firmware/):
 * @code
 *   osp_sensor s[8] = {...};            // geometry, resolution, noise, calibration
 *   osp_layout layout;                  // ~2 KB with OSP_MAX_SENSORS = 16
 *   osp_estimator est;
 *   osp_sample out;
 *   if (osp_layout_init(&layout, 8, s) != OSP_OK) { ... }
 *   osp_estimator_init(&est, &layout, 1);
 *   for (;;) { read_sensors(counts); osp_update(&est, counts, &out); use(out.quat); }
 * @endcode
 */
#ifndef OPTOSPHERE_H
#define OPTOSPHERE_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/**
 * Largest number of sensors a layout may have; sets the size of the structs below.
 * Define it identically for every translation unit (e.g. `-DOSP_MAX_SENSORS=8` on the
 * command line); osp_max_sensors() reports the value the library was compiled with.
 * The sensor pattern is a 32-bit mask, hence the limit of 32.
 */
#ifndef OSP_MAX_SENSORS
#define OSP_MAX_SENSORS 16
#endif
#if OSP_MAX_SENSORS < 1 || OSP_MAX_SENSORS > 32
#error "OSP_MAX_SENSORS must be between 1 and 32"
#endif

/* "NaN = no reading" is the contract of every input row: a build that assumes there are no
 * NaNs would silently use missing readings.  The core needs IEEE 754 double precision
 * (a double-precision FPU or its emulation; float is not enough for the attitude chain). */
#if defined(__FAST_MATH__) || (defined(__FINITE_MATH_ONLY__) && __FINITE_MATH_ONLY__)
#error "optosphere needs NaN and inf: do not build it with -ffast-math or -ffinite-math-only"
#endif

/**
 * 1: the build's FPU has single precision only (Cortex-M4F), where every double operation
 * is ~60 emulated instructions. Then (a) a row whose counts are whole numbers below 2^20 is
 * solved in 32-bit fixed point (L c, or B^T W c for the monitor's patterns, with the
 * matrix scaled to 31 bits per row: error at most 2^-31 of the row's largest entry times
 * the sum of |counts|), only when that bound is within OSP_FIXED_MAX_ERROR_RAD (1e-9 rad
 * per sample, far below the sensor noise; ~1e-13 rad measured at 0.5 rad/s), else in
 * double; and (b) the monitor's statistics are float (OSP_MONITOR_FLOAT in osp_monitor.h).
 * The attitude chain and covariance stay double.
 * Default: 1 where __ARM_FP says single precision only, else 0; define it to choose.
 */
/** Bound of the fixed-point solve's error per sample and axis, rad (OSP_SP_FPU): a row whose
 *  sum of |counts| could exceed it is solved in double instead. */
#define OSP_FIXED_MAX_ERROR_RAD 1e-9

#ifndef OSP_SP_FPU
#if defined(__ARM_FP) && !(__ARM_FP & 8)
#define OSP_SP_FPU 1
#else
#define OSP_SP_FPU 0
#endif
#endif

/** Largest parameter count of the recursive least-squares step, osp_rls_update(). */
#define OSP_RLS_MAX_PARAMS 8

/** Flag bit of a sample: its increment could not be solved, because the sensors with a
 *  reading cannot observe all three rotation axes. The attitude output is NaN and the
 *  chain carries on as if the shell had not turned (as `FLAG_UNSOLVED` in Python). */
#define OSP_FLAG_UNSOLVED 1u

/** Flag bit of a sample: an earlier sample was unsolved, so the attitude lacks that
 *  interval's (unknown) rotation, and its 1-sigma covers only what was measured. Set on
 *  every sample after the first unsolved one (as `FLAG_AFTER_GAP` in Python). */
#define OSP_FLAG_AFTER_GAP 32u

/** The time-gap rule (osp_estimator_time(); docs/conventions.md §3.2 "Time gaps"; Python
 *  optosphere.io.log.time_gaps): a sample whose interval t_n - t_(n-1) exceeds gap_factor
 *  (default OSP_GAP_FACTOR) times the median of the up to OSP_GAP_WINDOW intervals before it
 *  (at least OSP_GAP_MIN_INTERVALS of them) ends a jump in t: samples were lost, the
 *  rotation in between is unknown, and it and every later sample carry OSP_FLAG_AFTER_GAP.
 *  The rule looks only backwards, so a log, its pieces and a stream get the same flags. */
#define OSP_GAP_FACTOR 5.0
#define OSP_GAP_WINDOW 16
#define OSP_GAP_MIN_INTERVALS 4

/** Largest plausible |count| of one reading: 2^31, the range of a 32-bit delta register.
 *  A larger value (or NaN, inf) is not a reading: the sensor is treated as giving none,
 *  so one corrupted value can neither overflow the arithmetic nor spoil the monitor's
 *  running window sums (as `files.MAX_COUNT` in Python, which refuses such logs). */
#define OSP_MAX_COUNT 2147483648.0

/** Largest plausible increment per sample, rad: half a turn. A larger (or non-finite)
 *  solution cannot come from motion the sensors can follow; it comes from corrupted counts,
 *  and the sample is treated as unsolved instead of entering the attitude. */
#define OSP_MAX_INCREMENT_RAD 3.14159265358979323846

/** A pattern of sensors is unobservable when the smallest eigenvalue of its information
 *  matrix is at most this fraction of the largest eigenvalue of the full layout's. */
#define OSP_SINGULAR_REL 1e-10

/** Flag bit returned (never in an output row) by osp_update* while decimating: the sample was
 *  folded into the output interval, which is not complete yet, and `out` was not filled. */
#define OSP_FLAG_PENDING (1u << 30)

/** Motion models of the increments (osp_estimator_set_motion()). */
enum osp_motion {
    /** The rotation axis is fixed within each interval, so the increment phi_n is the
     *  integrated rate dtheta_n (the paper's model and simulation). */
    OSP_MOTION_FIXED_AXIS = 0,
    /** Physical, continuous motion (the default): phi_n is dtheta_n corrected for the
     *  non-commutativity of the rotation within the interval (coning), from the previous
     *  OSP_CONING_ORDER increments (docs/motion.md). */
    OSP_MOTION_CONTINUOUS = 1
};

/** Previous increments the coning correction uses (its order: the residual coning drift
 *  falls as (omega h)^(2 OSP_CONING_ORDER + 2) for cone frequency omega, interval h). */
#define OSP_CONING_ORDER 3

/** Status codes: 0 is success, errors are negative. */
enum osp_status {
    OSP_OK = 0,
    OSP_EINVAL = -1,        /**< an argument is out of range or not finite */
    OSP_EUNOBSERVABLE = -2, /**< the full layout cannot observe all three axes */
    OSP_ESINGULAR = -3      /**< a matrix that must be positive definite is not */
};

/** One sensor as installed (docs/conventions.md §2-3). All vectors in frame C. Zero-initialise it
 *  (`osp_sensor s = {0}` or memset) before filling it field by field: fields added later
 *  (rounding) then keep their defaults. */
typedef struct osp_sensor {
    double position_mm[3];  /**< r_i: centre of the sphere to the observed point, mm */
    double x_axis[3];       /**< designed measuring x axis (normalised by init) */
    double y_axis[3];       /**< designed measuring y axis, orthogonal to x within 1e-6 */
    double counts_per_mm;   /**< resolution, CPI / 25.4, > 0 */
    double noise_mm;        /**< 1-sigma white noise per axis per sample, mm, >= 0 (> 0 without rounding) */
    double misalignment_deg;/**< theta_i, turn about the optical axis (paper eq. 16-18) */
    double scale[2];        /**< kx_i, ky_i per-axis scale factors (1 if uncalibrated) */
    /** 1: whole counts with the sub-count remainder carried (Layout.rounding): each reading
     *  also carries e_n - e_(n-1), e uniform in +-1/2 count (variance 1/6 per reading,
     *  -1/12 with the next), whose effect on the attitude telescopes. 0 (default): none. */
    int rounding;
    /** Covariance of the calibrated (misalignment_deg, scale[0], scale[1]), deg^2, deg, 1
     *  (Layout.calibration_cov): the attitude covariance then includes what the calibration's
     *  own uncertainty does to it. All zero (default): the installation is exact. */
    double calibration_cov[3][3];
} osp_sensor;

/** Weighted least-squares gain of one pattern of sensors with a reading (paper eq. 7). */
typedef struct osp_gain {
    uint32_t mask;   /**< bit i set: sensor i has a reading */
    int solved;      /**< 1 if the pattern observes all 3 axes; else gain and cov are 0 */
    /** L, rad per count: `phi_rad[k] = sum_j gain[k][j] * counts[j]`, zero for missing
     *  sensors' columns. Shape (3, 2N) of a (3, 2*OSP_MAX_SENSORS) array. */
    double gain_rad_per_count[3][2 * OSP_MAX_SENSORS];
    double cov_rad2[3][3]; /**< increment covariance P = (B^T W B)^-1, rad^2 (white + rounding) */
    /** L S_e L^T, rad^2: the rounding errors' part shared with the next row's increment of
     *  the same pattern (S_e: 1/12 count^2 per rounding error, shared within a class of
     *  osp_layout.round_class); 0 without rounding. */
    double cov_round_rad2[3][3];
    /** What shared rounding errors add to the increment's covariance beyond cov_rad2 (which
     *  assumes independent readings), / 2, rad^2; 0 without classes of several readings. */
    double cov_pair_rad2[3][3];
} osp_gain;

/**
 * A layout ready for estimation: reading matrices with the calibration applied and the
 * gain of the full pattern precomputed. Filled by osp_layout_init(); read-only after.
 */
typedef struct osp_layout {
    int n_sensors;
    /** B_i = counts_per_mm_i E_i H_i: counts per rad of rotation (paper eq. 5, 16-18),
     *  E_i = diag(kx, ky) M'(theta_i), H_i = [x_i y_i]^T [r_i x]. Shape (N, 2, 3). */
    double reading_counts_per_rad[OSP_MAX_SENSORS][2][3];
    /** w_i = 1 / (noise_i^2 + 2 round_var_i), noise_i = noise_mm_i counts_per_mm_i: weight
     *  per count^2, the inverse of one reading's variance. */
    double weight_per_count2[OSP_MAX_SENSORS];
    /** Variance of one rounding error e of sensor i, count^2: 1/12 with rounding, else 0. */
    double round_var_count2[OSP_MAX_SENSORS];
    /** noise_i^2, count^2: the white part of a reading's variance. */
    double white_var_count2[OSP_MAX_SENSORS];
    int any_rounding; /**< some sensor rounds */
    /** Readings 2i + a whose reading matrices are equal or opposite (to 1e-9 of the largest
     *  entry) count the same displacement: their rounding errors are equal or opposite
     *  (Layout.rounding_classes). round_class: the first reading of its class (-1: no
     *  rounding), round_sign: +-1. */
    int round_class[2 * OSP_MAX_SENSORS];
    double round_sign[2 * OSP_MAX_SENSORS];
    int any_pairs; /**< some class has more than one reading */
    /** The calibration's uncertainty (osp_sensor.calibration_cov): per sensor the covariance
     *  and counts_per_mm dE/dp of p = (theta per degree, kx, ky), E = diag(kx, ky) M'(theta),
     *  and H_i (mm per rad), from which d(counts)/dp = counts_per_mm dE/dp H_i phi. */
    double cal_cov[OSP_MAX_SENSORS][3][3];
    double cal_de[OSP_MAX_SENSORS][3][2][2];
    double sens_mm_per_rad[OSP_MAX_SENSORS][2][3];
    int any_cal; /**< some sensor has a calibration covariance */
    /** The calibration's covariance with the terms between sensors, (3N, 3N) row-major in
     *  sensor order (osp_layout_set_calibration_cov; refers to, does not copy, the caller's
     *  array), or NULL: the per-sensor blocks cal_cov are all. */
    const double *cal_full;
    /** w_i B_i^T B_i, upper triangle {xx, xy, xz, yy, yz, zz}, rad^-2. */
    double info_rad2inv[OSP_MAX_SENSORS][6];
    /** Largest eigenvalue of the full layout's information, rad^-2 (the scale of the
     *  observability test). */
    double info_max_rad2inv;
    uint32_t full_mask;  /**< all sensors */
    osp_gain full;       /**< gain of the full pattern */
#if OSP_SP_FPU
    /** The full gain in fixed point: L[k][j] = full_gain_q[k][j] * 2^-full_gain_shift[k]. */
    int32_t full_gain_q[3][2 * OSP_MAX_SENSORS];
    int full_gain_shift[3];
    /** B^T W in fixed point, the same way (any pattern's B^T W c, for the monitor). */
    int32_t btw_q[3][2 * OSP_MAX_SENSORS];
    int btw_shift[3];
    /** Largest |entry| of each row of B^T W (bounds the fixed-point error of a pattern). */
    double btw_max_abs[3];
    /** Largest sum of |counts| whose fixed-point solve is within OSP_FIXED_MAX_ERROR_RAD;
     *  a row beyond it is solved in double. */
    int64_t full_fixed_max_sum;
#endif
} osp_layout;

/**
 * Streaming estimator state. Refers to (does not copy) its layout, which must outlive it.
 */
typedef struct osp_estimator {
    const osp_layout *layout;
    double quat[4];          /**< attitude q_n (unit, not sign-canonicalised) */
    double cov_c_rad2[3][3]; /**< attitude error covariance in C, rad^2 */
    int with_cov;            /**< propagate the covariance */
    uint64_t n_samples;      /**< samples processed since init/reset */
    uint64_t n_unsolved;     /**< unsolved samples since init/reset (gaps in the chain) */
    osp_gain memo[2];        /**< memo of the last two patterns other than the full one */
    int memo_last;           /**< memo slot of the latest of them */
    uint32_t prev_mask;      /**< sensors the previous sample was solved from */
    int prev_solved;         /**< the previous sample was solved (its rounding errors are shared) */
    /** F_n = Exp(phi_n) F_(n-1) + L_n J_n (3 x 3N): the attitude error per unit of each
     *  sensor's calibration error (osp_layout.cal_cov); cov adds F S F^T. */
    double cal_f[3][3 * OSP_MAX_SENSORS];
    /** 1 (the default of osp_estimator_init): osp_update* fill euler_deg and
     *  sigma_euler_deg. 0: they are left NaN and not computed, which saves the trigonometry
     *  (about a third of a monitored sample on a Cortex-M4F); osp_quat_to_euler_zyx_deg()
     *  gives the angles of out.quat when they are wanted. osp_run() decides by its
     *  euler_deg / sigma_euler_deg pointers instead. */
    int with_euler;
    /* Motion model and decimation (osp_estimator_set_motion; docs/motion.md). */
    int motion;              /**< OSP_MOTION_CONTINUOUS (default of init) or OSP_MOTION_FIXED_AXIS */
    int decimate;            /**< input samples per output interval, >= 1 (default 1) */
    int n_history;           /**< previous dtheta the coning correction may use, 0..OSP_CONING_ORDER */
    double history_rad[OSP_CONING_ORDER][3]; /**< dtheta of the previous samples, newest first */
    int n_sub;               /**< samples folded into the pending output interval */
    int n_sub_used;          /**< sensors used: the fewest over the pending interval's samples */
    double fold_quat[4];     /**< product of the pending samples' increments (decimating) */
    double fold_cov_rad2[3][3]; /**< sum of the pending samples' increment covariances */
    unsigned fold_flags;     /**< flags of the pending samples (UNSOLVED if one was) */
    int fold_valid;          /**< 1 if a pending sample was solved */
    /* The time-gap rule (osp_estimator_time; OSP_GAP_FACTOR). */
    /** A jump in t is an interval beyond gap_factor times the median of the previous ones;
     *  OSP_GAP_FACTOR after init; set it after init to change it (<= 0 or NaN: no rule). */
    double gap_factor;
    double t_recent[OSP_GAP_WINDOW + 1]; /**< the latest times given, a ring (t_next is the next slot) */
    int n_recent;            /**< times in t_recent, 0..OSP_GAP_WINDOW + 1 */
    int t_next;              /**< slot of t_recent the next time goes to */
    uint64_t n_timed;        /**< the sample number (1-based) of the latest time given */
    uint64_t gap_sample;     /**< sample number of the first jump in t since init/reset; 0: none */
    /** NULL (default): the estimator chains the increments. Else each output sample's increment
     *  quaternion and covariance term go here and the attitude and covariance stay as they
     *  are: the blocked batch (osp_batch.h) chains them in order itself. */
    struct osp_increment *record;
} osp_estimator;

/** An output sample's increment, for osp_estimator.record: the chain's step is then
 *  q_n = dq (x) q_(n-1) (renormalised) and P_C,n = R(dq) P_C,n-1 R(dq)^T + q_rad2, if applied. */
typedef struct osp_increment {
    double dq[4];         /**< the increment's quaternion (the fold's product when decimating) */
    double q_rad2[3][3];  /**< its covariance term Q_n (rounding cross terms included), rad^2 */
    int applied;          /**< 0: the sample was not solved and the chain does not move */
} osp_increment;

/** Result of one sample. */
typedef struct osp_sample {
    double quat[4];            /**< attitude, w >= 0; NaN if unsolved */
    double euler_deg[3];       /**< {psi_z, psi_y, psi_x}, deg; NaN if unsolved */
    double phi_rad[3];         /**< increment of the interval, in C, rad; NaN if unsolved */
    double cov_c_rad2[3][3];   /**< attitude covariance in C, rad^2 (0 without cov) */
    double sigma_euler_deg[3]; /**< 1-sigma of euler_deg (inf at gimbal lock; 0 without cov) */
    int n_used;                /**< sensors with a reading */
    unsigned flags;            /**< OSP_FLAG_* bits */
} osp_sample;

/** OSP_MAX_SENSORS as compiled into the library. */
int osp_max_sensors(void);

/* ------------------------------------------------------------------ rotations */

/** Hamilton product out = p (x) q. out may alias p or q. */
void osp_quat_multiply(const double p[4], const double q[4], double out[4]);

/** Quaternion of a rotation vector (paper eq. 8): {cos(a/2), phi/a sin(a/2)}, a = |phi|.
 *  For a < 0.1 rad (per sample: 100 rad/s at 1 kHz) cos(a/2) and sin(a/2)/a are their
 *  Taylor series to the a^8 term, whose remainder is below 1e-19: exact to double precision,
 *  without sqrt, sin or cos (a tenth of the cost where double is emulated). */
void osp_quat_from_rotvec(const double phi_rad[3], double q[4]);

/** Rotation matrix R (row-major 3x3) of a unit quaternion, v_C = R v_S. */
void osp_quat_to_matrix(const double q[4], double R[3][3]);

/** Z-Y-X Euler angles {psi_z, psi_y, psi_x} in degrees of a unit quaternion.
 *  psi_y = asin(-R20) in [-90, 90]; at gimbal lock (|R20| > 1 - 1e-12) psi_x = 0 and the
 *  whole rotation about z goes to psi_z (as scipy); psi_z, psi_x in (-180, 180]. */
void osp_quat_to_euler_zyx_deg(const double q[4], double euler_deg[3]);

/* ------------------------------------------------------------------ layout */

/**
 * Set up a layout: reading matrices with calibration, weights, and the full pattern's
 * gain. Axes are normalised; they must be orthogonal within 1e-6.
 *
 * @param lay        layout to fill (caller-owned)
 * @param n_sensors  N, 1 <= N <= OSP_MAX_SENSORS
 * @param sensors    N sensors
 * @return OSP_OK; OSP_EINVAL for a bad argument; OSP_EUNOBSERVABLE if all sensors together
 *         cannot observe the three rotation axes.
 */
int osp_layout_init(osp_layout *lay, int n_sensors, const osp_sensor sensors[]);

/**
 * Give the layout the calibration's whole covariance of every sensor's (misalignment_deg,
 * scale[0], scale[1]), (3N, 3N) row-major in sensor order, deg^2, deg, 1 (Python:
 * Layout.calibration_cov_full): a self-calibration's parameters are correlated between
 * sensors through the increments they share, and the attitude covariance's calibration share
 * F S F^T (osp_sensor.calibration_cov) then uses all of S. The layout refers to `cov` (it must
 * outlive the layout); its diagonal blocks replace the sensors' calibration_cov. Call after
 * osp_layout_init and before the estimators start. NULL: back to the per-sensor blocks (as
 * they are now).
 * @return OSP_OK, or OSP_EINVAL (not finite or not symmetric) with the layout unchanged
 */
int osp_layout_set_calibration_cov(osp_layout *lay, const double *cov);

/**
 * Gain of any pattern of sensors (paper eq. 7): `L = (B^T W B)^-1 B^T W` over the
 * sensors in `mask`, and the increment covariance. A pattern is unsolved (solved = 0,
 * zero gain and covariance) if the smallest eigenvalue of its information is at most
 * OSP_SINGULAR_REL times lay->info_max_rad2inv. About 0.2 us for 8 sensors.
 */
void osp_layout_gain(const osp_layout *lay, uint32_t mask, osp_gain *g);

/**
 * Noise-free counts of a rotation (the forward model, docs/conventions.md §2): counts[2i + a] =
 * sum_k reading_counts_per_rad[i][a][k] phi_rad[k], for every sensor. For self-tests and
 * simulation; the estimator inverts it exactly for every solvable pattern.
 * @param counts 2N values out
 */
void osp_layout_predict(const osp_layout *lay, const double phi_rad[3], double counts[]);

/* ------------------------------------------------------------------ estimation */

/**
 * Start an estimator at the identity attitude with zero covariance.
 * @param with_cov  1: propagate the attitude covariance and Euler 1-sigma; 0: skip.
 */
void osp_estimator_init(osp_estimator *est, const osp_layout *lay, int with_cov);

/** Set the attitude (normalised; need not have w >= 0; NULL: identity) and covariance
 *  (rad^2, symmetric positive semi-definite; NULL: zero), and restart the sample count.
 *  @return OSP_OK, or OSP_EINVAL (non-finite or zero quaternion, covariance not finite,
 *          not symmetric or not positive semi-definite) with the estimator unchanged. */
int osp_estimator_reset(osp_estimator *est, const double quat[4], const double cov_c_rad2[3][3]);

/**
 * Choose the motion model of the increments and the decimation; clears the coning history
 * and any pending output interval (the attitude and covariance are kept).
 *
 * With OSP_MOTION_CONTINUOUS the increment of sample n is (the C-frame form of the
 * strapdown coning correction, Bortz's equation with the sign of docs/conventions.md §1):
 *
 *     phi_n = d_n + d_n x (c_1 d_(n-1) + c_2 d_(n-2) + c_3 d_(n-3))
 *
 * with d the integrated rates and c the coefficients of the previous-sample algorithm of
 * the order the history allows (1/12; 7/60, -1/60; 113/840, -13/420, 1/280). With
 * `decimate` k > 1, k samples are folded into one output interval (the fast loop: per
 * sample the correction above, its quaternion and one product, Q = q(phi_k) ... q(phi_1);
 * the covariance is the sum of the samples'), and the attitude, covariance and outputs are
 * updated once per k samples (the slow loop: q_n = Q q_(n-1), out.phi_rad = Log Q); the
 * other calls return OSP_FLAG_PENDING without filling `out`.
 *
 * @param motion    OSP_MOTION_FIXED_AXIS or OSP_MOTION_CONTINUOUS
 * @param decimate  samples per output, >= 1
 * @return OSP_OK or OSP_EINVAL (nothing changed)
 */
int osp_estimator_set_motion(osp_estimator *est, int motion, int decimate);

/**
 * The time of a sample, for the time-gap rule (OSP_GAP_FACTOR): call it once per sample, in
 * order, before or after the sample's osp_update* call. The time goes to the sample after
 * the later of the last one timed and the last one processed (so samples processed without
 * a time are skipped, and a program may give the times of a block of samples before
 * processing them). A jump in t marks that sample and every later one OSP_FLAG_AFTER_GAP
 * (until osp_estimator_reset), as Python's time_gaps does. It does not restart the coning
 * history: a changed interval needs osp_estimator_restart_coning() before that sample (as
 * Python's coning.restarts, which a jump always is).
 *
 * @param t_s  the sample's time, s (any unit works: the rule compares intervals), finite,
 *             larger than the previous one
 * @return 1 if the interval ending at t_s is a jump in t, 0 if not, OSP_EINVAL (time not
 *         finite or not increasing: not registered, nothing changed)
 */
int osp_estimator_time(osp_estimator *est, double t_s);

/** Forget the previous increments of the coning correction: call it when the next sample
 *  does not follow the last one at the same interval (a dropped sample, a time gap) or when
 *  the last one is suspect (the monitor's OSP_FLAG_UNRESOLVED, done by osp_update_monitored).
 *  A sample the estimator could not solve clears the history by itself. */
void osp_estimator_restart_coning(osp_estimator *est);

/**
 * Process one sample whose sensors with a reading are given by a mask.
 *
 * Increment (paper eq. 7), its quaternion (eq. 8), the chain q_n = q(phi_n) (x) q_(n-1)
 * renormalised, Euler angles, and, with covariance, P_C,n = A P_C,n-1 A^T + P_n - (A X_n
 * + X_n^T A^T), A = Exp(phi_n), X_n = L_(n-1) S_e L_n^T the rounding errors the two
 * increments share (first-order; the same as Python's attitude_covariance).
 *
 * @param counts  2N counts (dx, dy per sensor) over the interval; entries of sensors not
 *                in `mask` are not read.
 * @param mask    bit i set: sensor i has a reading
 * @param out     result; may be NULL (the state still advances)
 * @return out->flags
 */
unsigned osp_update_masked(osp_estimator *est, const double counts[], uint32_t mask, osp_sample *out);

/**
 * Process one sample; a sensor has a reading unless its dx or dy is NaN or infinite.
 * A missing reading is data, not an error: with too few sensors the sample is flagged
 * OSP_FLAG_UNSOLVED (NaN attitude) and the next sample carries on.
 * @return out->flags
 */
unsigned osp_update(osp_estimator *est, const double counts[], osp_sample *out);

/**
 * Process n samples; the same arithmetic as n calls of osp_update(). With decimation
 * (osp_estimator_set_motion) the outputs have one row per completed output interval:
 * (est->n_sub + n) / est->decimate rows, counted before the call. Every output pointer
 * may be NULL to skip that output (Euler angles are not computed if both euler_deg and
 * sigma_euler_deg are NULL; cov/sigma need with_cov).
 *
 * @param counts          n * 2N counts, row-major (n, N, 2)
 * @param quat            n * 4
 * @param euler_deg       n * 3
 * @param phi_rad         n * 3
 * @param cov_c_rad2      n * 9 (row-major 3x3 per sample)
 * @param sigma_euler_deg n * 3
 * @param n_used          n
 * @param flags           n
 * @return number of unsolved samples
 */
size_t osp_run(osp_estimator *est, size_t n, const double *counts, double *quat, double *euler_deg,
               double *phi_rad, double *cov_c_rad2, double *sigma_euler_deg, int64_t *n_used,
               int64_t *flags);

/* ------------------------------------------------------------------ calibration */

/**
 * One step of weighted recursive least squares with forgetting (paper eq. 21-22), for
 * p parameters x and a 2-row measurement y = A x + e, e of variance 1/w per row:
 *
 *     S = A P A^T + (lambda / w) I_2         (2x2)
 *     K = P A^T S^-1                         (p x 2)
 *     x <- x + K (y - A x)
 *     P <- (P - K A P) / lambda
 *     P <- (P + P^T) / 2
 *
 * w = 0 means the row carries no information: x is unchanged and only P <- P / lambda.
 *
 * With lambda = 1 and w = 1 / noise variance, P is the covariance of x. With forgetting it
 * is not: P is the inverse of the discounted information sum lambda^m w A^T A, and the
 * estimate's covariance is P D P with D = sum lambda^(2m) w A^T A (D <- lambda^2 D + w A^T A
 * per valid row), up to (1 + lambda) smaller in variance (Python:
 * optosphere.calibration.rls.forgetting_covariance).
 *
 * @param p       number of parameters, 1 <= p <= OSP_RLS_MAX_PARAMS
 * @param x       p parameters, updated
 * @param P       p*p covariance, row-major, updated
 * @param A       2*p, row-major (2, p)
 * @param y       2 measurements
 * @param w       weight >= 0 (1 / noise variance)
 * @param lambda  forgetting factor in (0, 1]; 1 = none
 * @return OSP_OK; OSP_EINVAL (bad p, lambda, w, or non-finite A, y) or OSP_ESINGULAR (S not
 *         positive definite) leave x and P unchanged.
 */
int osp_rls_update(int p, double x[], double P[], const double A[], const double y[2], double w,
                   double lambda);

/**
 * n steps of osp_rls_update() over rows A (n, 2, p), y (n, 2), w (n).
 * @param x_history  n * p, x after every step, or NULL
 * @param failed_at  if not NULL, set to the index of the failing row (n if none)
 * @return OSP_OK, or the first failing step's status (x, P as after the row before it)
 */
int osp_rls_run(int p, double x[], double P[], size_t n, const double *A, const double *y,
                const double *w, double lambda, double *x_history, size_t *failed_at);

#ifdef __cplusplus
}
#endif

#endif /* OPTOSPHERE_H */
