/*
 * optosphere C99 core: see optosphere.h for the contract. The NumPy implementation in
 * src/optosphere/estimate.py and rotation.py is the readable reference; this file follows
 * it step by step so both agree to rounding (tests/test_core.py checks 1e-12).
 */
#include "optosphere.h"
#include "osp_internal.h"

#include <math.h>
#include <string.h>

/* SSE2 (every x86-64) for the covariance recursion of the chain (cov_step): two entries per
 * operation, each lane the scalar expression's operations in its order, so the SIMD and the
 * portable build give the same bits. OSP_NO_SIMD: the portable code on x86 too. */
#if defined(__SSE2__) && !defined(OSP_NO_SIMD)
#include <emmintrin.h>
#define OSP_SSE2 1
#else
#define OSP_SSE2 0
#endif

#define OSP_PI 3.14159265358979323846
/* The same constants as numpy.degrees / numpy.radians (x * (180/pi), x * (pi/180)). */
#define OSP_DEG_PER_RAD (180.0 / OSP_PI)
#define OSP_RAD_PER_DEG (OSP_PI / 180.0)
/* Below this angle^2 (rad^2) the rotation vector's quaternion uses Taylor series. */
#define OSP_SERIES_ANGLE2_RAD2 1e-2
/* |R20| beyond this is gimbal lock (as rotation.quat_as_euler_zyx_deg). */
#define OSP_GIMBAL_LOCK (1.0 - 1e-12)
/* |cos psi_y| at or below this: 1-sigma of psi_z, psi_x is infinite (as rotation.euler_zyx_jacobian_inv). */
#define OSP_SIGMA_LOCK 1e-9

#if defined(__GNUC__)
#define OSP_INLINE_ALWAYS __attribute__((always_inline)) inline
#define OSP_NOINLINE __attribute__((noinline))
#else
#define OSP_INLINE_ALWAYS inline
#define OSP_NOINLINE
#endif

int osp_max_sensors(void) { return OSP_MAX_SENSORS; }

/* ------------------------------------------------------------------ rotations */

void osp_quat_multiply(const double p[4], const double q[4], double out[4])
{
    const double pw = p[0], px = p[1], py = p[2], pz = p[3];
    const double qw = q[0], qx = q[1], qy = q[2], qz = q[3];
    out[0] = pw * qw - px * qx - py * qy - pz * qz;
    out[1] = pw * qx + px * qw + py * qz - pz * qy;
    out[2] = pw * qy - px * qz + py * qw + pz * qx;
    out[3] = pw * qz + px * qy - py * qx + pz * qw;
}

void osp_quat_from_rotvec(const double phi_rad[3], double q[4])
{
    const double a2 = phi_rad[0] * phi_rad[0] + phi_rad[1] * phi_rad[1] + phi_rad[2] * phi_rad[2];
    double c, k;
    if (a2 < OSP_SERIES_ANGLE2_RAD2) {
        /* h = a/2: cos h = 1 - h^2/2 + h^4/24 - h^6/720 + h^8/40320 (remainder h^10/10! <
         * 3e-20 for a < 0.1), sin(h)/a = (1 - h^2/6 + h^4/120 - h^6/5040 + h^8/362880) / 2. */
        const double h2 = 0.25 * a2;
        c = 1.0 - h2 * (1.0 / 2 - h2 * (1.0 / 24 - h2 * (1.0 / 720 - h2 * (1.0 / 40320))));
        k = 0.5 - h2 * (1.0 / 12 - h2 * (1.0 / 240 - h2 * (1.0 / 10080 - h2 * (1.0 / 725760))));
    } else {
        const double angle = sqrt(a2), half = 0.5 * angle;
        c = cos(half);
        k = sin(half) / angle;
    }
    q[0] = c;
    q[1] = k * phi_rad[0];
    q[2] = k * phi_rad[1];
    q[3] = k * phi_rad[2];
}

/* The body of osp_quat_to_matrix, inlined where the chain's covariance step needs R (the same
 * expressions: the same bits). */
static inline void quat_matrix(const double q[4], double R[3][3])
{
    const double w = q[0], x = q[1], y = q[2], z = q[3];
    R[0][0] = 1 - 2 * (y * y + z * z);
    R[0][1] = 2 * (x * y - w * z);
    R[0][2] = 2 * (x * z + w * y);
    R[1][0] = 2 * (x * y + w * z);
    R[1][1] = 1 - 2 * (x * x + z * z);
    R[1][2] = 2 * (y * z - w * x);
    R[2][0] = 2 * (x * z - w * y);
    R[2][1] = 2 * (y * z + w * x);
    R[2][2] = 1 - 2 * (x * x + y * y);
}

void osp_quat_to_matrix(const double q[4], double R[3][3]) { quat_matrix(q, R); }

/* Z-Y-X angles {psi_z, psi_y, psi_x} in radians, before the (-180, 180] wrap; returns 1 at
 * gimbal lock. Inlined into each caller (as GCC did by itself before the 1-sigma's path got a
 * function of its own). */
static OSP_INLINE_ALWAYS int euler_zyx_rad(const double q[4], double e[3])
{
    const double w = q[0], x = q[1], y = q[2], z = q[3];
    const double s = -2 * (x * z - w * y); /* -R20 = sin(psi_y) */
    const double sc = s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s);
    e[1] = asin(sc);
    if (fabs(s) > OSP_GIMBAL_LOCK) {
        /* psi_x is not observable: put the whole rotation about z into psi_z. */
        e[2] = 0.0;
        e[0] = atan2(-2 * (x * y - w * z), 1 - 2 * (x * x + z * z)); /* -R01, R11 */
        return 1;
    }
    e[2] = atan2(2 * (y * z + w * x), 1 - 2 * (x * x + y * y)); /* R21, R22 */
    e[0] = atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z)); /* R10, R00 */
    return 0;
}

static void euler_rad_to_deg(const double e[3], double deg[3])
{
    deg[0] = e[0] * OSP_DEG_PER_RAD;
    deg[1] = e[1] * OSP_DEG_PER_RAD;
    deg[2] = e[2] * OSP_DEG_PER_RAD;
    /* atan2 gives -180 for a negative zero; the contract's interval is (-180, 180]. */
    if (deg[0] <= -180.0) deg[0] += 360.0;
    if (deg[2] <= -180.0) deg[2] += 360.0;
}

void osp_quat_to_euler_zyx_deg(const double q[4], double euler_deg[3])
{
    double e[3];
    euler_zyx_rad(q, e);
    euler_rad_to_deg(e, euler_deg);
}

/* ------------------------------------------------------------------ small linear algebra */

/* Symmetric 3x3 as its upper triangle {xx, xy, xz, yy, yz, zz}. */

/* LDL^T of a symmetric 3x3; returns 1 iff all pivots are > 0, i.e. the matrix is positive
 * definite (Sylvester). l = {l10, l20, l21}. */
static int ldl3(const double a[6], double d[3], double l[3])
{
    d[0] = a[0];
    if (!(d[0] > 0.0)) return 0;
    l[0] = a[1] / d[0];
    l[1] = a[2] / d[0];
    d[1] = a[3] - l[0] * a[1];
    if (!(d[1] > 0.0)) return 0;
    l[2] = (a[4] - l[1] * a[1]) / d[1];
    d[2] = a[5] - l[1] * a[2] - l[2] * l[2] * d[1];
    return d[2] > 0.0;
}

/* Inverse of A = L D L^T as M^T D^-1 M with M = L^-1; full symmetric 3x3 out. */
static void ldl3_inverse(const double d[3], const double l[3], double inv[3][3])
{
    const double m[3][3] = {{1.0, 0.0, 0.0}, {-l[0], 1.0, 0.0}, {l[0] * l[2] - l[1], -l[2], 1.0}};
    const double dinv[3] = {1.0 / d[0], 1.0 / d[1], 1.0 / d[2]}; /* 3 divisions, not 18 */
    int j, k, i;
    for (j = 0; j < 3; j++) {
        for (k = j; k < 3; k++) {
            double s = 0.0;
            for (i = 0; i < 3; i++) s += m[i][j] * m[i][k] * dinv[i];
            inv[j][k] = inv[k][j] = s;
        }
    }
}

int osp_internal_sym3_inverse(const double a[6], double scale, double inv[3][3])
{
    double b[6], d[3], l[3];
    int j, k;
    for (j = 0; j < 6; j++) b[j] = a[j] / scale;
    if (!ldl3(b, d, l)) return 0;
    ldl3_inverse(d, l, inv);
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) inv[j][k] /= scale;
    return 1;
}

/* Largest eigenvalue of a symmetric 3x3 by cyclic Jacobi rotations (set-up only). */
static double sym3_max_eigenvalue(const double a[6])
{
    double m[3][3] = {{a[0], a[1], a[2]}, {a[1], a[3], a[4]}, {a[2], a[4], a[5]}};
    static const int pairs[3][2] = {{0, 1}, {0, 2}, {1, 2}};
    int sweep, k, i, j;
    for (sweep = 0; sweep < 50; sweep++) {
        const double off = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
        const double diag = m[0][0] * m[0][0] + m[1][1] * m[1][1] + m[2][2] * m[2][2];
        if (off <= 1e-36 * diag || off == 0.0) break;
        for (k = 0; k < 3; k++) {
            const int p = pairs[k][0], q = pairs[k][1];
            double theta, t, c, s, J[3][3], T[3][3];
            if (m[p][q] == 0.0) continue;
            /* Rotation in the (p, q) plane that zeroes m[p][q] (Numerical Recipes' jacobi). */
            theta = (m[q][q] - m[p][p]) / (2.0 * m[p][q]);
            t = fabs(theta) > 1e150 ? 0.5 / theta
                                    : (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
            c = 1.0 / sqrt(t * t + 1.0);
            s = t * c;
            memset(J, 0, sizeof J);
            J[0][0] = J[1][1] = J[2][2] = 1.0;
            J[p][p] = c;
            J[q][q] = c;
            J[p][q] = s;
            J[q][p] = -s;
            for (i = 0; i < 3; i++) /* T = M J */
                for (j = 0; j < 3; j++) T[i][j] = m[i][0] * J[0][j] + m[i][1] * J[1][j] + m[i][2] * J[2][j];
            for (i = 0; i < 3; i++) /* M = J^T T */
                for (j = 0; j < 3; j++) m[i][j] = J[0][i] * T[0][j] + J[1][i] * T[1][j] + J[2][i] * T[2][j];
        }
    }
    return fmax(m[0][0], fmax(m[1][1], m[2][2]));
}

/* ------------------------------------------------------------------ layout */

static int finite3(const double v[3]) { return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]); }

static void cross3(const double a[3], const double b[3], double out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static int normalize3(const double v[3], double out[3])
{
    const double n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    if (!(n > 0.0) || !isfinite(n)) return 0;
    out[0] = v[0] / n;
    out[1] = v[1] / n;
    out[2] = v[2] / n;
    return 1;
}

#if OSP_SP_FPU
int64_t osp_fixed_max_sum(double max_abs_entry)
{
    const double lim = OSP_FIXED_MAX_ERROR_RAD * 2147483648.0 / max_abs_entry;
    return lim >= 1e15 ? (int64_t)1000000000000000 : (lim > 0.0 ? (int64_t)lim : 0);
}

/* A 3 x n matrix in fixed point: per row, the shift that puts its largest entry just below
 * 2^31 (M[k][j] ~ q[k][j] * 2^-shift[k], to 2^-32 of the row's largest entry). */
static void to_fixed(double M[3][2 * OSP_MAX_SENSORS], int n, int32_t q[3][2 * OSP_MAX_SENSORS], int shift[3])
{
    int j, k, e;
    for (k = 0; k < 3; k++) {
        double big = 0.0, sc;
        for (j = 0; j < n; j++)
            if (fabs(M[k][j]) > big) big = fabs(M[k][j]);
        if (!(big > 0.0)) big = 1.0;
        (void)frexp(big, &e); /* big < 2^e */
        shift[k] = 31 - e;
        sc = ldexp(1.0, shift[k]);
        for (j = 0; j < n; j++) {
            const double v = floor(M[k][j] * sc + 0.5);
            q[k][j] = v >= 2147483647.0 ? 2147483647 : (v <= -2147483647.0 ? -2147483647 : (int32_t)v);
        }
    }
}
#endif

int osp_layout_init(osp_layout *lay, int n_sensors, const osp_sensor sensors[])
{
    double info[6] = {0, 0, 0, 0, 0, 0};
    int i, a, j, k;
    if (lay == NULL || sensors == NULL || n_sensors < 1 || n_sensors > OSP_MAX_SENSORS) return OSP_EINVAL;
    memset(lay, 0, sizeof *lay);
    lay->n_sensors = n_sensors;
    lay->full_mask = n_sensors == 32 ? 0xFFFFFFFFu : ((uint32_t)1 << n_sensors) - 1u;
    for (i = 0; i < n_sensors; i++) {
        const osp_sensor *s = &sensors[i];
        double ax[2][3], h[2][3], e[2][2], c, sn, dot;
        const double cpm = s->counts_per_mm, noise = s->noise_mm;
        if (!finite3(s->position_mm) || !isfinite(s->misalignment_deg) || !isfinite(s->scale[0]) ||
            !isfinite(s->scale[1]) || !(cpm > 0.0) || !isfinite(cpm) || !(noise >= 0.0) || !isfinite(noise) ||
            (noise == 0.0 && !s->rounding))
            return OSP_EINVAL;
        if (!normalize3(s->x_axis, ax[0]) || !normalize3(s->y_axis, ax[1])) return OSP_EINVAL;
        dot = ax[0][0] * ax[1][0] + ax[0][1] * ax[1][1] + ax[0][2] * ax[1][2];
        if (fabs(dot) > 1e-6) return OSP_EINVAL;
        /* H_i = [x_i y_i]^T [r_i x] (paper eq. 5): row a is axis_a^T [r x] = (axis_a x r)^T. */
        cross3(ax[0], s->position_mm, h[0]);
        cross3(ax[1], s->position_mm, h[1]);
        {
            /* The calibration's covariance and dE/dp (solver.calibration_jacobian). */
            const double th = s->misalignment_deg * OSP_RAD_PER_DEG, ct = cos(th), st = sin(th);
            const double kx = s->scale[0], ky = s->scale[1];
            const double de[3][2][2] = {{{-kx * st * OSP_RAD_PER_DEG, kx * ct * OSP_RAD_PER_DEG},
                                         {-ky * ct * OSP_RAD_PER_DEG, -ky * st * OSP_RAD_PER_DEG}},
                                        {{ct, st}, {0.0, 0.0}},
                                        {{0.0, 0.0}, {-st, ct}}};
            int p2, b2;
            for (p2 = 0; p2 < 3; p2++)
                for (a = 0; a < 2; a++)
                    for (b2 = 0; b2 < 2; b2++) lay->cal_de[i][p2][a][b2] = de[p2][a][b2] * cpm;
            for (a = 0; a < 2; a++)
                for (k = 0; k < 3; k++) lay->sens_mm_per_rad[i][a][k] = h[a][k];
            for (p2 = 0; p2 < 3; p2++)
                for (k = 0; k < 3; k++) {
                    if (!isfinite(s->calibration_cov[p2][k])) return OSP_EINVAL;
                    lay->cal_cov[i][p2][k] = s->calibration_cov[p2][k];
                    if (s->calibration_cov[p2][k] != 0.0) lay->any_cal = 1;
                }
        }
        /* E_i = diag(kx, ky) M'(theta), M' = [[cos, sin], [-sin, cos]] (paper eq. 17-18). */
        c = cos(s->misalignment_deg * OSP_RAD_PER_DEG);
        sn = sin(s->misalignment_deg * OSP_RAD_PER_DEG);
        e[0][0] = s->scale[0] * c;
        e[0][1] = s->scale[0] * sn;
        e[1][0] = s->scale[1] * -sn;
        e[1][1] = s->scale[1] * c;
        for (a = 0; a < 2; a++)
            for (k = 0; k < 3; k++)
                lay->reading_counts_per_rad[i][a][k] = (e[a][0] * h[0][k] + e[a][1] * h[1][k]) * cpm;
        /* One reading's variance: white noise plus, for a whole-count sensor, the difference
         * of two rounding errors (2 x 1/12 count^2). */
        lay->white_var_count2[i] = (noise * cpm) * (noise * cpm);
        lay->round_var_count2[i] = s->rounding ? 1.0 / 12.0 : 0.0;
        if (s->rounding) lay->any_rounding = 1;
        lay->weight_per_count2[i] = 1.0 / (lay->white_var_count2[i] + 2.0 * lay->round_var_count2[i]);
        {
            const double *b0 = lay->reading_counts_per_rad[i][0], *b1 = lay->reading_counts_per_rad[i][1];
            const double w = lay->weight_per_count2[i];
            static const int idx[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
            for (j = 0; j < 6; j++) {
                const int r = idx[j][0], q = idx[j][1];
                lay->info_rad2inv[i][j] = (w * b0[r]) * b0[q] + (w * b1[r]) * b1[q];
                info[j] += lay->info_rad2inv[i][j];
            }
        }
    }
    /* Classes of readings sharing their rounding errors (as Layout.rounding_classes). */
    {
        double bmax = 0.0, tol;
        const int R = 2 * n_sensors;
        for (i = 0; i < n_sensors; i++)
            for (a = 0; a < 2; a++)
                for (k = 0; k < 3; k++)
                    if (fabs(lay->reading_counts_per_rad[i][a][k]) > bmax) bmax = fabs(lay->reading_counts_per_rad[i][a][k]);
        tol = 1e-9 * bmax;
        for (j = 0; j < R; j++) {
            lay->round_class[j] = -1;
            lay->round_sign[j] = 1.0;
        }
        for (j = 0; j < R; j++) {
            const double *bj = lay->reading_counts_per_rad[j / 2][j % 2];
            int m;
            if (!sensors[j / 2].rounding || lay->round_class[j] >= 0) continue;
            lay->round_class[j] = j;
            for (m = j + 1; m < R; m++) {
                const double *bm = lay->reading_counts_per_rad[m / 2][m % 2];
                double sg;
                if (!sensors[m / 2].rounding || lay->round_class[m] >= 0) continue;
                for (sg = 1.0; sg >= -1.0; sg -= 2.0) {
                    if (fabs(bm[0] - sg * bj[0]) <= tol && fabs(bm[1] - sg * bj[1]) <= tol && fabs(bm[2] - sg * bj[2]) <= tol) {
                        lay->round_class[m] = j;
                        lay->round_sign[m] = sg;
                        lay->any_pairs = 1;
                        break;
                    }
                }
            }
        }
    }
    lay->info_max_rad2inv = sym3_max_eigenvalue(info);
    if (!(lay->info_max_rad2inv > 0.0) || !isfinite(lay->info_max_rad2inv)) return OSP_EUNOBSERVABLE;
    osp_layout_gain(lay, lay->full_mask, &lay->full);
#if OSP_SP_FPU
    {
        double btw[3][2 * OSP_MAX_SENSORS];
        for (i = 0; i < n_sensors; i++)
            for (a = 0; a < 2; a++)
                for (k = 0; k < 3; k++)
                    btw[k][2 * i + a] = lay->weight_per_count2[i] * lay->reading_counts_per_rad[i][a][k];
        double worst = 0.0;
        to_fixed(lay->full.gain_rad_per_count, 2 * n_sensors, lay->full_gain_q, lay->full_gain_shift);
        to_fixed(btw, 2 * n_sensors, lay->btw_q, lay->btw_shift);
        for (k = 0; k < 3; k++) {
            double bl = 0.0, bg = 0.0;
            for (j = 0; j < 2 * n_sensors; j++) {
                bl = fmax(bl, fabs(lay->full.gain_rad_per_count[k][j]));
                bg = fmax(bg, fabs(btw[k][j]));
            }
            lay->btw_max_abs[k] = bg;
            worst = fmax(worst, bl);
        }
        /* |error| <= 2^-31 max|L_k| sum|c| (rounding to nearest of the 31-bit entries). */
        lay->full_fixed_max_sum = osp_fixed_max_sum(worst);
    }
#endif
    return lay->full.solved ? OSP_OK : OSP_EUNOBSERVABLE;
}

#if OSP_SP_FPU
/* x as a whole number of magnitude below 2^20, from its bits (no emulated double op). */
static int whole_count(double x, int32_t *out)
{
    uint64_t u;
    int e;
    uint64_t mant;
    memcpy(&u, &x, sizeof u);
    if ((u << 1) == 0) {
        *out = 0;
        return 1;
    }
    e = (int)((u >> 52) & 0x7FF) - 1023;
    if (e < 0 || e >= 20) return 0; /* fraction, too large, inf or NaN */
    mant = (u & 0xFFFFFFFFFFFFFull) | 0x10000000000000ull;
    if (mant & ((1ull << (52 - e)) - 1u)) return 0; /* has a fraction */
    *out = (int32_t)(mant >> (52 - e));
    if (u >> 63) *out = -*out;
    return 1;
}

int osp_solve_full_fixed(const osp_layout *lay, const double counts[], double phi_rad[3])
{
    int32_t c[2 * OSP_MAX_SENSORS];
    int64_t acc[3] = {0, 0, 0}, sum = 0;
    const int n = 2 * lay->n_sensors;
    int j, k;
    for (j = 0; j < n; j++) {
        if (!whole_count(counts[j], &c[j])) return 0;
        sum += c[j] < 0 ? -(int64_t)c[j] : c[j];
    }
    if (sum > lay->full_fixed_max_sum) return 0; /* the error bound would exceed 1e-9 rad */
    /* |L_q| < 2^31, |c| < 2^20, at most 64 terms: |acc| < 2^57, no overflow. */
    for (j = 0; j < n; j++)
        for (k = 0; k < 3; k++) acc[k] += (int64_t)lay->full_gain_q[k][j] * c[j];
    for (k = 0; k < 3; k++) phi_rad[k] = ldexp((double)acc[k], -lay->full_gain_shift[k]);
    return 1;
}

int osp_btwc_fixed(const osp_layout *lay, const double counts[], uint32_t mask, int64_t max_sum, double btwc[3])
{
    int32_t c[2 * OSP_MAX_SENSORS];
    int64_t acc[3] = {0, 0, 0}, sum = 0;
    int i, k;
    for (i = 0; i < lay->n_sensors; i++) {
        if (!((mask >> i) & 1u)) continue;
        if (!whole_count(counts[2 * i], &c[2 * i]) || !whole_count(counts[2 * i + 1], &c[2 * i + 1])) return 0;
        sum += (c[2 * i] < 0 ? -(int64_t)c[2 * i] : c[2 * i]) + (c[2 * i + 1] < 0 ? -(int64_t)c[2 * i + 1] : c[2 * i + 1]);
    }
    if (sum > max_sum) return 0;
    for (i = 0; i < lay->n_sensors; i++) {
        if (!((mask >> i) & 1u)) continue;
        for (k = 0; k < 3; k++)
            acc[k] += (int64_t)lay->btw_q[k][2 * i] * c[2 * i] + (int64_t)lay->btw_q[k][2 * i + 1] * c[2 * i + 1];
    }
    for (k = 0; k < 3; k++) btwc[k] = ldexp((double)acc[k], -lay->btw_shift[k]);
    return 1;
}
#endif

int osp_layout_set_calibration_cov(osp_layout *lay, const double *cov)
{
    const int m = 3 * lay->n_sensors;
    int j, k, i;
    if (cov == NULL) {
        lay->cal_full = NULL;
        return OSP_OK;
    }
    for (j = 0; j < m; j++)
        for (k = 0; k < m; k++) {
            const double a = cov[j * m + k], b = cov[k * m + j];
            if (!isfinite(a) || fabs(a - b) > 1e-9 * (fabs(a) + fabs(b))) return OSP_EINVAL;
        }
    lay->cal_full = cov;
    lay->any_cal = 0;
    for (i = 0; i < lay->n_sensors; i++)
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) lay->cal_cov[i][j][k] = cov[(3 * i + j) * m + 3 * i + k];
    for (j = 0; j < m * m; j++)
        if (cov[j] != 0.0) lay->any_cal = 1;
    return OSP_OK;
}

int osp_layout_cov(const osp_layout *lay, uint32_t mask, double cov_rad2[3][3])
{
    double info[6] = {0, 0, 0, 0, 0, 0}, shifted[6], d[3], l[3], inv[3][3];
    const double scale = 1.0 / lay->info_max_rad2inv;
    int i, j, k;
    mask &= lay->full_mask;
    for (i = 0; i < lay->n_sensors; i++)
        if ((mask >> i) & 1u)
            for (j = 0; j < 6; j++) info[j] += lay->info_rad2inv[i][j];
    /* Work on info / lambda_max(full) so the test and the inverse are scale-free. */
    for (j = 0; j < 6; j++) info[j] *= scale;
    /* lambda_min(info) > OSP_SINGULAR_REL  <=>  info - OSP_SINGULAR_REL I is positive
     * definite: the NumPy reference's eigenvalue test, without eigenvalues. */
    memcpy(shifted, info, sizeof shifted);
    shifted[0] -= OSP_SINGULAR_REL;
    shifted[3] -= OSP_SINGULAR_REL;
    shifted[5] -= OSP_SINGULAR_REL;
    if (!ldl3(shifted, d, l) || !ldl3(info, d, l)) return 0; /* unsolved */
    if (cov_rad2 == NULL) return 1;
    ldl3_inverse(d, l, inv);
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) cov_rad2[j][k] = inv[j][k] * scale; /* P = (B^T W B)^-1 */
    return 1;
}

void osp_layout_gain(const osp_layout *lay, uint32_t mask, osp_gain *g)
{
    int i, j, k;
    mask &= lay->full_mask;
    memset(g, 0, sizeof *g);
    g->mask = mask;
    if (!osp_layout_cov(lay, mask, g->cov_rad2)) {
        memset(g->cov_rad2, 0, sizeof g->cov_rad2);
        return; /* unsolved: zero gain */
    }
    /* L = P B^T W (paper eq. 7), column by column; missing sensors keep zero columns. */
    for (i = 0; i < lay->n_sensors; i++) {
        int a;
        if (!((mask >> i) & 1u)) continue;
        for (a = 0; a < 2; a++) {
            const double *b = lay->reading_counts_per_rad[i][a];
            const double w = lay->weight_per_count2[i];
            const double bw[3] = {b[0] * w, b[1] * w, b[2] * w};
            for (k = 0; k < 3; k++)
                g->gain_rad_per_count[k][2 * i + a] =
                    g->cov_rad2[k][0] * bw[0] + g->cov_rad2[k][1] * bw[1] + g->cov_rad2[k][2] * bw[2];
        }
    }
    if (lay->any_rounding) {
        /* L S_e L^T = sum over classes c of G_c G_c^T / 12, G_c = sum_{a in c} sign_a L_a;
         * cov_pair = (that - sum_a L_a L_a^T / 12) for the classes of several readings. */
        /* (No per-class array: a small stack for firmware; set-up cost only, O(N^2).) */
        const int R = 2 * lay->n_sensors;
        int c, m;
        for (c = 0; c < R; c++) {
            double G[3] = {0.0, 0.0, 0.0};
            if (lay->round_class[c] < 0) continue;
            for (j = 0; j < 3; j++)
                for (k = 0; k < 3; k++)
                    g->cov_pair_rad2[j][k] -= g->gain_rad_per_count[j][c] * g->gain_rad_per_count[k][c] / 12.0;
            if (lay->round_class[c] != c) continue;
            for (m = c; m < R; m++)
                if (lay->round_class[m] == c)
                    for (k = 0; k < 3; k++) G[k] += lay->round_sign[m] * g->gain_rad_per_count[k][m];
            for (j = 0; j < 3; j++)
                for (k = 0; k < 3; k++) g->cov_round_rad2[j][k] += G[j] * G[k] / 12.0;
        }
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) g->cov_pair_rad2[j][k] = lay->any_pairs ? g->cov_pair_rad2[j][k] + g->cov_round_rad2[j][k] : 0.0;
    }
    g->solved = 1;
}

void osp_layout_predict(const osp_layout *lay, const double phi_rad[3], double counts[])
{
    int i, a;
    for (i = 0; i < lay->n_sensors; i++)
        for (a = 0; a < 2; a++) {
            const double *b = lay->reading_counts_per_rad[i][a];
            counts[2 * i + a] = b[0] * phi_rad[0] + b[1] * phi_rad[1] + b[2] * phi_rad[2];
        }
}

/* ------------------------------------------------------------------ estimation */

void osp_estimator_init(osp_estimator *est, const osp_layout *lay, int with_cov)
{
    memset(est, 0, sizeof *est);
    est->layout = lay;
    est->with_cov = with_cov != 0;
    est->with_euler = 1;
    est->quat[0] = 1.0;
    /* The memo never holds the full pattern (that one is precomputed): mark it empty. */
    est->memo[0].mask = est->memo[1].mask = lay->full_mask;
    est->memo_last = 0;
    est->prev_solved = 2; /* the start: the sensors' remainders are zero */
    est->motion = OSP_MOTION_CONTINUOUS; /* physical motion (docs/motion.md) */
    est->decimate = 1;
    est->n_sub_used = lay->n_sensors;
    est->gap_factor = OSP_GAP_FACTOR;
}

int osp_estimator_time(osp_estimator *est, double t_s)
{
    double d[OSP_GAP_WINDOW], last, dmin, ref, v;
    int k = 0, j, m, gap = 0;
    const int cap = OSP_GAP_WINDOW + 1;
    if (!isfinite(t_s)) return OSP_EINVAL;
    last = est->n_recent > 0 ? est->t_recent[(est->t_next + cap - 1) % cap] : 0.0;
    if (est->n_recent > 0 && !(t_s > last)) return OSP_EINVAL;
    if (est->n_timed < est->n_samples) est->n_timed = est->n_samples;
    est->n_timed++;
    /* The intervals before this one, oldest first: between the stored times. */
    for (j = est->n_recent - 1; j >= 1; j--) {
        const int a = (est->t_next + cap - 1 - j) % cap, b = (est->t_next + cap - j) % cap;
        d[k++] = est->t_recent[b] - est->t_recent[a];
    }
    if (k >= OSP_GAP_MIN_INTERVALS && est->gap_factor > 0.0) {
        const double dt = t_s - last;
        dmin = d[0];
        for (j = 1; j < k; j++)
            if (d[j] < dmin) dmin = d[j];
        /* The median is at least the smallest interval: only beyond that is the sort needed. */
        if (dt > est->gap_factor * dmin) {
            for (j = 1; j < k; j++) { /* insertion sort of at most OSP_GAP_WINDOW values */
                v = d[j];
                for (m = j - 1; m >= 0 && d[m] > v; m--) d[m + 1] = d[m];
                d[m + 1] = v;
            }
            ref = (k % 2) ? d[k / 2] : (d[k / 2 - 1] + d[k / 2]) / 2.0; /* as numpy.median */
            gap = dt > est->gap_factor * ref;
        }
    }
    est->t_recent[est->t_next] = t_s;
    est->t_next = (est->t_next + 1) % cap;
    if (est->n_recent < cap) est->n_recent++;
    if (gap && est->gap_sample == 0) est->gap_sample = est->n_timed;
    return gap;
}

/* Forget the coning history and any pending output interval. */
static void fold_clear(osp_estimator *est)
{
    memset(est->history_rad, 0, sizeof est->history_rad);
    memset(est->fold_quat, 0, sizeof est->fold_quat);
    est->fold_quat[0] = 1.0;
    memset(est->fold_cov_rad2, 0, sizeof est->fold_cov_rad2);
    est->n_history = est->n_sub = est->fold_valid = 0;
    est->n_sub_used = est->layout->n_sensors;
    est->fold_flags = 0;
}

int osp_estimator_set_motion(osp_estimator *est, int motion, int decimate)
{
    if ((motion != OSP_MOTION_FIXED_AXIS && motion != OSP_MOTION_CONTINUOUS) || decimate < 1) return OSP_EINVAL;
    est->motion = motion;
    est->decimate = decimate;
    fold_clear(est);
    return OSP_OK;
}

void osp_estimator_restart_coning(osp_estimator *est) { est->n_history = 0; }

/* Coefficients of the previous-sample coning correction by the number of previous samples
 * available (row m: c_1..c_m), chosen so that a pure cone's drift is matched to
 * (omega h)^(2m+1) (docs/motion.md has the derivation and the measured residuals). */
static const double coning_coef[OSP_CONING_ORDER + 1][OSP_CONING_ORDER] = {
    {0.0, 0.0, 0.0},
    {1.0 / 12.0, 0.0, 0.0},
    {7.0 / 60.0, -1.0 / 60.0, 0.0},
    {113.0 / 840.0, -13.0 / 420.0, 1.0 / 280.0}};

/* Rotation vector of a unit quaternion, angle in [0, pi] (as rotation.quat_as_rotvec). */
static void quat_to_rotvec(const double q_in[4], double phi[3])
{
    const double n = sqrt(q_in[0] * q_in[0] + q_in[1] * q_in[1] + q_in[2] * q_in[2] + q_in[3] * q_in[3]);
    const double sg = q_in[0] < 0.0 ? -1.0 : 1.0;
    const double w = sg * q_in[0] / n, x = sg * q_in[1] / n, y = sg * q_in[2] / n, z = sg * q_in[3] / n;
    const double s = sqrt(x * x + y * y + z * z);
    const double k = s < 1e-8 ? 2.0 / w : 2.0 * atan2(s, w) / s;
    phi[0] = k * x;
    phi[1] = k * y;
    phi[2] = k * z;
}

/* The fast loop: turn one sample's integrated rate d (in phi; valid: solved) into its
 * rotation vector phi = d + d x (c . history) and, decimating, compose it into the pending
 * output interval, whose covariance sums the samples'. Returns 1 when the interval is
 * complete, with phi set to its increment (the rotation vector of est->fold_quat when
 * decimating), else 0. As estimation/coning.py, operation for operation. */
static int fold(osp_estimator *est, int valid, double phi[3], const double P[3][3])
{
    int j, k;
    if (valid) {
        const double *c = coning_coef[est->motion == OSP_MOTION_CONTINUOUS ? est->n_history : 0];
        double v[3], x[3];
        for (k = 0; k < 3; k++)
            v[k] = c[0] * est->history_rad[0][k] + c[1] * est->history_rad[1][k] + c[2] * est->history_rad[2][k];
        cross3(phi, v, x);
        for (k = 0; k < 3; k++) {
            est->history_rad[2][k] = est->history_rad[1][k];
            est->history_rad[1][k] = est->history_rad[0][k];
            est->history_rad[0][k] = phi[k];
            phi[k] += x[k];
        }
        if (est->n_history < OSP_CONING_ORDER) est->n_history++;
        if (est->decimate > 1) { /* the slow loop's increment: the exact product of the fast ones */
            double dq[4];
            osp_quat_from_rotvec(phi, dq);
            osp_quat_multiply(dq, est->fold_quat, est->fold_quat);
        }
        /* The interval's covariance sums its samples' only when decimating: otherwise the
         * step uses the sample's own P and clears this sum after every row. */
        if (est->with_cov && est->decimate > 1)
            for (j = 0; j < 3; j++)
                for (k = 0; k < 3; k++) est->fold_cov_rad2[j][k] += P[j][k];
        est->fold_valid = 1;
    } else {
        est->n_history = 0; /* no neighbour across an unknown increment */
        est->fold_flags |= OSP_FLAG_UNSOLVED;
    }
    if (++est->n_sub < est->decimate) return 0;
    if (est->decimate > 1) quat_to_rotvec(est->fold_quat, phi);
    return 1;
}

int osp_estimator_reset(osp_estimator *est, const double quat[4], const double cov_c_rad2[3][3])
{
    double q[4] = {1.0, 0.0, 0.0, 0.0}, n = 0.0, big = 0.0;
    int j, k;
    if (quat != NULL) {
        for (j = 0; j < 4; j++) {
            if (!isfinite(quat[j])) return OSP_EINVAL;
            if (fabs(quat[j]) > big) big = fabs(quat[j]);
        }
        if (!(big > 0.0)) return OSP_EINVAL;
        for (j = 0; j < 4; j++) {
            q[j] = quat[j] / big; /* scaled first: no overflow or underflow in the norm */
            n += q[j] * q[j];
        }
        n = sqrt(n);
        for (j = 0; j < 4; j++) q[j] /= n;
    }
    if (cov_c_rad2 != NULL) {
        const double(*P)[3] = cov_c_rad2;
        double m2;
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) {
                if (!isfinite(P[j][k])) return OSP_EINVAL;
                if (fabs(P[j][k] - P[k][j]) > 1e-12 * (fabs(P[j][k]) + fabs(P[k][j])) + 1e-300) return OSP_EINVAL;
            }
        /* Positive semi-definite: non-negative principal minors (to rounding). */
        for (j = 0; j < 3; j++)
            if (P[j][j] < 0.0) return OSP_EINVAL;
        for (j = 0; j < 3; j++) {
            k = (j + 1) % 3;
            m2 = P[j][j] * P[k][k] - P[j][k] * P[k][j];
            if (m2 < -1e-12 * P[j][j] * P[k][k]) return OSP_EINVAL;
        }
        m2 = P[0][0] * (P[1][1] * P[2][2] - P[1][2] * P[2][1]) - P[0][1] * (P[1][0] * P[2][2] - P[1][2] * P[2][0]) +
             P[0][2] * (P[1][0] * P[2][1] - P[1][1] * P[2][0]);
        if (m2 < -1e-12 * P[0][0] * P[1][1] * P[2][2]) return OSP_EINVAL;
    }
    for (j = 0; j < 4; j++) est->quat[j] = q[j];
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) est->cov_c_rad2[j][k] = cov_c_rad2 != NULL ? cov_c_rad2[j][k] : 0.0;
    est->n_samples = 0;
    est->n_unsolved = 0;
    est->n_recent = est->t_next = 0; /* a new start: the time-gap rule restarts too */
    est->n_timed = est->gap_sample = 0;
    est->prev_solved = 2; /* a new start, as init: the sensors' remainders are zero */
    memset(est->cal_f, 0, sizeof est->cal_f);
    fold_clear(est);
    return OSP_OK;
}


/* The gain of a pattern with missing sensors, solved on the fly (a 3x3 LDL^T) and kept for
 * the next rows, which usually have the same sensors missing. Two slots: the previous row's
 * gain stays while this one's is computed (the rounding cross term needs both). */
static const osp_gain *memo_gain(osp_estimator *est, uint32_t mask)
{
    int slot = est->memo_last;
    if (est->memo[slot].mask != mask) {
        slot = 1 - slot;
        if (est->memo[slot].mask != mask) osp_layout_gain(est->layout, mask, &est->memo[slot]);
    }
    est->memo_last = slot;
    return &est->memo[slot];
}

/* The Euler 1-sigma outside gimbal lock from R's entries, without trig, square roots or
 * divisions but one (the general form below has four of each kind and sits on the parallel
 * outputs pass of every row): 1 when written, 0 (nothing written) at or near gimbal lock or
 * for a covariance with an inf or NaN, which osp_attitude_outputs leaves to sigma_general.
 * With cy^2 = R00^2 + R10^2 (column 0 of R: cos psi_y (cos psi_z, sin psi_z)) and
 * cz = R00/cy, sz = R10/cy, sy = -R20, the rows of J^-1 (see sigma_general) give, with
 * w = (R00, R10) P_xy (R00, R10)^T = cy^2 u:
 *   v_2 = w / cy^4,  v_1 = ((R10, -R00) P_xy (R10, -R00)^T) / cy^2,
 *   v_0 = (sy / cy^2) (sy w / cy^2 + R00 (p02 + p20) + R10 (p12 + p21)) + p22,
 * the same quantities as sigma_general's to rounding (a few ulp). */
static inline int sigma_fast(const double quat[4], const double P[3][3], double sigma[3])
{
    const double w = quat[0], x = quat[1], y = quat[2], z = quat[3];
    const double s = -2 * (x * z - w * y); /* -R20 = sin(psi_y), as euler_zyx_rad */
    double r00, r10, c2, inv2, a, b, ab, wv, v0, v1, v2;
    if (fabs(s) > OSP_GIMBAL_LOCK) return 0; /* the lock branch: |s| <= 1 here, sy = s */
    r00 = 1 - 2 * (y * y + z * z);
    r10 = 2 * (x * y + w * z);
    c2 = r00 * r00 + r10 * r10; /* >= ~2e-12 outside the lock */
    if (!(c2 > OSP_SIGMA_LOCK * OSP_SIGMA_LOCK)) return 0;
    inv2 = 1.0 / c2;
    a = r00 * r00;
    b = r10 * r10;
    ab = (r00 * r10) * (P[0][1] + P[1][0]);
    wv = (a * P[0][0] + b * P[1][1]) + ab;
    v0 = (s * inv2) * (s * (wv * inv2) + (r00 * (P[0][2] + P[2][0]) + r10 * (P[1][2] + P[2][1]))) + P[2][2];
    /* v_0 holds every entry of P: finite v_0, finite P (an inf or NaN: the general form's
     * products, as the reference). */
    if (!isfinite(v0)) return 0;
    v1 = ((b * P[0][0] + a * P[1][1]) - ab) * inv2;
    v2 = wv * (inv2 * inv2);
#if OSP_SSE2
    {
        /* sigma_0 and sigma_1 in one square root: the row's division and square roots are
         * most of its 1-sigma time (one divide/sqrt unit). max(v, 0) as the scalar
         * v > 0.0 ? v : 0.0 (MAXPD returns its second operand, 0, for a NaN or -0 v): the
         * same bits. */
        const __m128d r = _mm_sqrt_pd(_mm_max_pd(_mm_set_pd(v1, v0), _mm_setzero_pd()));
        _mm_storeu_pd(sigma, _mm_mul_pd(r, _mm_set1_pd(OSP_DEG_PER_RAD)));
        if (isnan(v1)) sigma[1] = OSP_INF;
    }
#else
    sigma[0] = sqrt(v0 > 0.0 ? v0 : 0.0) * OSP_DEG_PER_RAD;
    sigma[1] = isnan(v1) ? OSP_INF : sqrt(v1 > 0.0 ? v1 : 0.0) * OSP_DEG_PER_RAD;
#endif
    sigma[2] = isnan(v2) ? OSP_INF : sqrt(v2 > 0.0 ? v2 : 0.0) * OSP_DEG_PER_RAD;
    return 1;
}

/* The Euler 1-sigma of any state (gimbal lock and non-finite covariances included) from the
 * Euler angles e and euler_zyx_rad's lock flag. */
static void sigma_general(const double quat[4], const double e[3], int lock, const double P[3][3], double sigma[3])
{
    int i, j, k;
    /* 1-sigma of the Euler angles: d[psi_z, psi_y, psi_x] = J^-1 eps for a C-frame
     * error eps, J = [e_z, Rz e_y, Rz Ry e_x] (rotation.euler_zyx_jacobian). Rows of
     * J^-1: psi_z: [sy cz, sy sz, cy]/cy; psi_y: [-sz, cz, 0]; psi_x: [cz, sz, 0]/cy.
     * Computed from the chain's angles even in unsolved rows, as the reference. */
    double cz, sz, cy, sy;
    if (!lock) {
        /* cos/sin of the angles from R itself (no trig): psi_z = atan2(R10, R00) and
         * cos(psi_y) = |(R00, R10)| >= ~1.4e-6 outside gimbal lock. */
        const double r00 = 1 - 2 * (quat[2] * quat[2] + quat[3] * quat[3]);
        const double r10 = 2 * (quat[1] * quat[2] + quat[0] * quat[3]);
        const double s = -2 * (quat[1] * quat[3] - quat[0] * quat[2]); /* -R20 = sin(psi_y), as euler_zyx_rad */
        cy = sqrt(r00 * r00 + r10 * r10);
        cz = r00 / cy;
        sz = r10 / cy;
        sy = s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s); /* sin(asin(s)) without the sin */
    } else {
        cz = cos(e[0]);
        sz = sin(e[0]);
        cy = cos(e[1]);
        sy = sin(e[1]);
    }
    {
        /* At gimbal lock psi_z and psi_x are not defined by the attitude (infinite
         * 1-sigma), but psi_y still is: its row has no 1/cy. */
        const int defined = fabs(cy) > OSP_SIGMA_LOCK;
        const double inv_cy = defined ? 1.0 / cy : 0.0;
        const double p00 = P[0][0], p01 = P[0][1], p02 = P[0][2], p10 = P[1][0], p11 = P[1][1], p12 = P[1][2],
                     p20 = P[2][0], p21 = P[2][1], p22 = P[2][2];
        /* v_i = r_i P r_i^T with the zeros of the rows skipped (for a finite P they add exact
         * zeros) and what the rows share computed once: r_2 = (cz, sz, 0) / cy,
         * r_1 = (-sz, cz, 0), r_0 = (sy / cy) (cz, sz, 0) + (0, 0, 1), so with
         * u = (cz, sz) P_xy (cz, sz)^T: v_2 = u / cy^2, v_0 = (sy/cy)^2 u + (sy/cy) (cz (p02 + p20)
         * + sz (p12 + p21)) + p22. */
        const double czz = cz * cz, szz = sz * sz, czsz = cz * sz, o01 = czsz * (p01 + p10);
        const double u = (czz * p00 + szz * p11) + o01, ty = sy * inv_cy;
        double v[3];
        v[0] = ty * (ty * u + (cz * (p02 + p20) + sz * (p12 + p21))) + p22;
        v[1] = (szz * p00 + czz * p11) - o01;
        v[2] = u * (inv_cy * inv_cy);
        if (!isfinite(v[0])) {
            /* v_0 has every entry of P (those of a zero coefficient as 0 * p, NaN for an
             * infinite p): P has an inf or NaN, or the sum overflows. Then every product,
             * as the reference's J^-1 P J^-T (where 0 * inf is NaN too). */
            const double rows[3][3] = {{sy * cz * inv_cy, sy * sz * inv_cy, 1.0}, {-sz, cz, 0.0},
                                       {cz * inv_cy, sz * inv_cy, 0.0}};
            for (i = 0; i < 3; i++) {
                v[i] = 0.0;
                for (j = 0; j < 3; j++)
                    for (k = 0; k < 3; k++) v[i] += rows[i][j] * P[j][k] * rows[i][k];
            }
        }
        /* NaN (a NaN covariance) is no knowledge: infinite; a rounding-negative is 0. */
        sigma[0] = !defined || isnan(v[0]) ? OSP_INF : sqrt(v[0] > 0.0 ? v[0] : 0.0) * OSP_DEG_PER_RAD;
        sigma[1] = isnan(v[1]) ? OSP_INF : sqrt(v[1] > 0.0 ? v[1] : 0.0) * OSP_DEG_PER_RAD;
        sigma[2] = !defined || isnan(v[2]) ? OSP_INF : sqrt(v[2] > 0.0 ? v[2] : 0.0) * OSP_DEG_PER_RAD;
    }
}

/* The end of a row's outputs: the covariance copied to cov (if not NULL) and NaN attitude in
 * an unsolved row (osp_attitude_outputs, attitude_outputs_sigma). */
static OSP_INLINE_ALWAYS void outputs_end(const double P[3][3], int unsolved, double quat[4], double euler_deg[3],
                                          double *cov)
{
    int j, k;
    if (cov != NULL)
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) cov[3 * j + k] = P[j][k];
    if (unsolved) {
        quat[0] = quat[1] = quat[2] = quat[3] = OSP_NAN;
        euler_deg[0] = euler_deg[1] = euler_deg[2] = OSP_NAN;
    }
}

/* osp_attitude_outputs with the 1-sigma: the usual 1-sigma first, while its operands are
 * still in registers (the atan2/asin calls would spill them). A function of its own (not
 * inlined) so that the path without the 1-sigma, the plain loop's, compiles as before. */
static OSP_NOINLINE void attitude_outputs_sigma(const double state[4], const double P[3][3], int unsolved,
                                                double quat[4], double euler_deg[3], double *cov, double *sigma)
{
    double e[3] = {0.0, 0.0, 0.0};
    int j, k, lock;
    for (j = 0; j < 4; j++) quat[j] = state[0] < 0.0 ? -state[j] : state[j];
    k = sigma_fast(quat, P, sigma);
    lock = euler_zyx_rad(quat, e);
    euler_rad_to_deg(e, euler_deg);
    if (!k) sigma_general(quat, e, lock, P, sigma);
    outputs_end(P, unsolved, quat, euler_deg, cov);
}

/* What a row outputs from the chain's state (quaternion, not sign-canonical, and covariance):
 * the attitude with w >= 0, Euler angles (if want_euler or sigma), the covariance copied to cov
 * and the Euler 1-sigma (each may be NULL); NaN attitude in an unsolved row. Shared by step()
 * and the blocked batch's fix-up (osp_batch.c), so both give the same outputs of a state. */
void osp_attitude_outputs(const double state[4], const double P[3][3], int unsolved, int want_euler, double quat[4],
                          double euler_deg[3], double *cov, double *sigma)
{
    double e[3] = {0.0, 0.0, 0.0};
    int j;
    if (sigma != NULL) {
        attitude_outputs_sigma(state, P, unsolved, quat, euler_deg, cov, sigma);
        return;
    }
    /* Output: w >= 0 (docs/conventions.md §1). */
    for (j = 0; j < 4; j++) quat[j] = state[0] < 0.0 ? -state[j] : state[j];
    if (want_euler) {
        euler_zyx_rad(quat, e);
        euler_rad_to_deg(e, euler_deg);
    }
    outputs_end(P, unsolved, quat, euler_deg, cov);
}

static inline void cov_step(const double R[3][3], double P[3][3], const double Q[3][3])
{
#if OSP_SSE2
    /* The portable arithmetic below, entry for entry, in pairs (lane 0, lane 1): T's columns as
     * (row 0, row 1) pairs, row 2's (t20, t21) and t22, then P's upper triangle as (00, 01),
     * (02, 12), (11, 22). Every lane sums ((a0 b0 + a1 b1) + a2 b2) + q as the scalar code does
     * (a product with its operands swapped is the same product): the same bits with about half
     * the instructions, on the blocked batch's in-order chain where the step was the largest
     * part (~200 instructions a row). All of P, R and Q is read before P is written. */
    const __m128d rc0 = _mm_set_pd(R[1][0], R[0][0]), rc1 = _mm_set_pd(R[1][1], R[0][1]),
                  rc2 = _mm_set_pd(R[1][2], R[0][2]); /* (r0k, r1k) */
    const __m128d r20 = _mm_set1_pd(R[2][0]), r21 = _mm_set1_pd(R[2][1]), r22 = _mm_set1_pd(R[2][2]);
    const __m128d p0 = _mm_loadu_pd(&P[0][0]), p1 = _mm_loadu_pd(&P[1][0]), p2 = _mm_loadu_pd(&P[2][0]); /* (pk0, pk1) */
    const double p02 = P[0][2], p12 = P[1][2], p22 = P[2][2];
    const __m128d q0 = _mm_loadu_pd(&Q[0][0]), q1 = _mm_set_pd(Q[1][2], Q[0][2]), q2 = _mm_set_pd(Q[2][2], Q[1][1]);
    /* (t0j, t1j) = (r00, r10) p0j + (r01, r11) p1j + (r02, r12) p2j */
    const __m128d tc0 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(rc0, _mm_unpacklo_pd(p0, p0)), _mm_mul_pd(rc1, _mm_unpacklo_pd(p1, p1))),
                                   _mm_mul_pd(rc2, _mm_unpacklo_pd(p2, p2)));
    const __m128d tc1 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(rc0, _mm_unpackhi_pd(p0, p0)), _mm_mul_pd(rc1, _mm_unpackhi_pd(p1, p1))),
                                   _mm_mul_pd(rc2, _mm_unpackhi_pd(p2, p2)));
    const __m128d tc2 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(rc0, _mm_set1_pd(p02)), _mm_mul_pd(rc1, _mm_set1_pd(p12))),
                                   _mm_mul_pd(rc2, _mm_set1_pd(p22)));
    /* (t20, t21) = r20 (p00, p01) + r21 (p10, p11) + r22 (p20, p21), and t22 */
    const __m128d t2 = _mm_add_pd(_mm_add_pd(_mm_mul_pd(r20, p0), _mm_mul_pd(r21, p1)), _mm_mul_pd(r22, p2));
    const double t22 = R[2][0] * p02 + R[2][1] * p12 + R[2][2] * p22;
    /* (P00, P01) = t00 (r00, r10) + t01 (r01, r11) + t02 (r02, r12) + (q00, q01) */
    const __m128d a = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_unpacklo_pd(tc0, tc0), rc0),
                                                       _mm_mul_pd(_mm_unpacklo_pd(tc1, tc1), rc1)),
                                            _mm_mul_pd(_mm_unpacklo_pd(tc2, tc2), rc2)),
                                 q0);
    /* (P02, P12) = (t00, t10) r20 + (t01, t11) r21 + (t02, t12) r22 + (q02, q12) */
    const __m128d b = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(tc0, r20), _mm_mul_pd(tc1, r21)), _mm_mul_pd(tc2, r22)), q1);
    /* (P11, P22) = (t10, t20) (r10, r20) + (t11, t21) (r11, r21) + (t12, t22) (r12, r22) + (q11, q22);
     * _mm_shuffle_pd(x, y, 1): (x1, y0), 3: (x1, y1) */
    const __m128d c = _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(_mm_shuffle_pd(tc0, t2, 1), _mm_shuffle_pd(rc0, r20, 1)),
                                                       _mm_mul_pd(_mm_shuffle_pd(tc1, t2, 3), _mm_shuffle_pd(rc1, r21, 1))),
                                            _mm_mul_pd(_mm_shuffle_pd(tc2, _mm_set_sd(t22), 1), _mm_shuffle_pd(rc2, r22, 1))),
                                 q2);
    _mm_storeu_pd(&P[0][0], a);                       /* P00, P01 */
    _mm_storeh_pd(&P[1][0], a);                       /* P10 = P01 */
    _mm_storel_pd(&P[0][2], b);                       /* P02 */
    _mm_storeu_pd(&P[1][1], _mm_shuffle_pd(c, b, 2)); /* P11, P12 */
    _mm_storeu_pd(&P[2][0], b);                       /* P20 = P02, P21 = P12 */
    _mm_storeh_pd(&P[2][2], c);                       /* P22 */
#else
    /* T = R P, then P = T R^T + Q (its upper triangle, mirrored), each sum left to right:
     * ((a0 b0 + a1 b1) + a2 b2) (+ Q). Every input read into a local first: the stores to P
     * may not then reload R and Q (they could alias P as far as the compiler knows), and the
     * straight line lets it schedule the 81 operations (the loops compiled to ~290
     * instructions a call). The same operations in the same order: the same bits. */
    const double r00 = R[0][0], r01 = R[0][1], r02 = R[0][2], r10 = R[1][0], r11 = R[1][1], r12 = R[1][2],
                 r20 = R[2][0], r21 = R[2][1], r22 = R[2][2];
    const double p00 = P[0][0], p01 = P[0][1], p02 = P[0][2], p10 = P[1][0], p11 = P[1][1], p12 = P[1][2],
                 p20 = P[2][0], p21 = P[2][1], p22 = P[2][2];
    const double q00 = Q[0][0], q01 = Q[0][1], q02 = Q[0][2], q11 = Q[1][1], q12 = Q[1][2], q22 = Q[2][2];
    const double t00 = r00 * p00 + r01 * p10 + r02 * p20, t01 = r00 * p01 + r01 * p11 + r02 * p21,
                 t02 = r00 * p02 + r01 * p12 + r02 * p22;
    const double t10 = r10 * p00 + r11 * p10 + r12 * p20, t11 = r10 * p01 + r11 * p11 + r12 * p21,
                 t12 = r10 * p02 + r11 * p12 + r12 * p22;
    const double t20 = r20 * p00 + r21 * p10 + r22 * p20, t21 = r20 * p01 + r21 * p11 + r22 * p21,
                 t22 = r20 * p02 + r21 * p12 + r22 * p22;
    P[0][0] = t00 * r00 + t01 * r01 + t02 * r02 + q00;
    P[0][1] = P[1][0] = t00 * r10 + t01 * r11 + t02 * r12 + q01;
    P[0][2] = P[2][0] = t00 * r20 + t01 * r21 + t02 * r22 + q02;
    P[1][1] = t10 * r10 + t11 * r11 + t12 * r12 + q11;
    P[1][2] = P[2][1] = t10 * r20 + t11 * r21 + t12 * r22 + q12;
    P[2][2] = t20 * r20 + t21 * r21 + t22 * r22 + q22;
#endif
}

void osp_cov_step(const double R[3][3], double P[3][3], const double Q[3][3]) { cov_step(R, P, Q); }

void osp_cov_step_quat(const double dq[4], double P[3][3], const double Q[3][3])
{
    double R[3][3];
    quat_matrix(dq, R); /* in registers: no store and reload of R, no calls */
    cov_step((const double(*)[3])R, P, Q);
}

void osp_chain_step(const double dq[4], double quat[4])
{
    double q[4], n;
    int j;
    osp_quat_multiply(dq, quat, q); /* q_n = q(phi_n) (x) q_(n-1), docs/conventions.md §1 */
    n = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3];
    if (fabs(n - 1.0) < 1e-6) {
        /* The chain stays unit to rounding: 1/sqrt(1 + d) = 1 - d/2 + 3d^2/8, remainder
         * 5|d|^3/16 < 1e-18, instead of a sqrt and four divisions. */
        const double d = n - 1.0, inv = 1.0 - d * (0.5 - 0.375 * d);
        for (j = 0; j < 4; j++) quat[j] = q[j] * inv;
    } else {
        n = sqrt(n);
        for (j = 0; j < 4; j++) quat[j] = q[j] / n;
    }
}

/* One sample. The single arithmetic path behind osp_update*, osp_run and so the Python
 * streaming and batch calls: they agree bit for bit. cov and sigma may be NULL. */
/* step_rec is inlined into its two callers, each with its constants folded: step() is the
 * sequential loop's step as it was (no recording arguments passed or tested), and
 * osp_internal_record_step the blocked batch's (no row outputs). */
static OSP_INLINE_ALWAYS unsigned step_rec(osp_estimator *est, const double *c, uint32_t mask,
                                           const osp_solution *sol, int want_euler, double *quat, double *euler_deg,
                                           double *phi, double *cov, double *sigma, double *rec_dq, double *rec_q)
{
    const osp_layout *lay = est->layout;
    const double(*P)[3];
    unsigned flags = 0;
    double Pout[3][3];
    int i, j, k, solved, apply;
    const osp_gain *g = NULL;
    /* Under decimation the output interval's covariance is the sum of its samples' (the fold):
     * the rounding cross term between intervals and the calibration share are not propagated
     * there (docs/motion.md); estimation/_engine_numpy.py makes the same choice. */
    const int coning = est->motion != OSP_MOTION_FIXED_AXIS || est->decimate > 1, decim = est->decimate > 1;
    osp_increment *const rec = est->record;
    /* Recording (est->record, or the blocked batch's own pass writing the increments straight
     * into its arrays: rec_dq != NULL), the chain is done later: the attitude and covariance
     * are not stepped, and in the direct form (rec_dq) no row outputs are made either (the
     * batch makes them from the chain's states, osp_block_outputs). */
    const int direct = rec_dq != NULL, recording = direct || rec != NULL;
    double *const out_dq = direct ? rec_dq : (rec != NULL ? rec->dq : NULL);
    double *const out_q = direct ? rec_q : (rec != NULL ? &rec->q_rad2[0][0] : NULL);

    mask &= lay->full_mask;
    if (sol != NULL) {
        solved = sol->solved;
        P = sol->cov_rad2;
        for (k = 0; k < 3; k++) phi[k] = sol->phi_rad[k];
    } else {
        g = mask == lay->full_mask ? &lay->full : memo_gain(est, mask);
        solved = g->solved;
        P = g->cov_rad2;
#if OSP_SP_FPU
        if (solved && mask == lay->full_mask && osp_solve_full_fixed(lay, c, phi)) solved = 2;
#endif
        if (solved == 1) {
            /* phi = L c over the sensors with a reading (paper eq. 7). */
            phi[0] = phi[1] = phi[2] = 0.0;
            for (i = 0; i < lay->n_sensors; i++) {
                if (!((mask >> i) & 1u)) continue;
                for (k = 0; k < 3; k++)
                    phi[k] += g->gain_rad_per_count[k][2 * i] * c[2 * i] + g->gain_rad_per_count[k][2 * i + 1] * c[2 * i + 1];
            }
        }
    }
    /* A corrupted count (finite but absurd) must not enter the state (the test is false
     * for NaN too). */
    apply = solved && phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2] <=
                          OSP_MAX_INCREMENT_RAD * OSP_MAX_INCREMENT_RAD;
    if (coning) {
        /* phi is the integrated rate dtheta: the coning correction and the fold of decimate
         * samples into one output interval (osp_estimator_set_motion). Without decimation
         * the sample's own gain, rounding cross term and calibration share stay as in the
         * fixed-axis step, with the corrected increment. */
        double Pf[3][3];
        if (decim && lay->any_pairs && apply) {
            /* The interval sums each sample's full increment covariance (shared rounding of
             * equal readings included, as the fixed-axis step adds it). */
            if (g == NULL) g = mask == lay->full_mask ? &lay->full : memo_gain(est, mask);
            for (j = 0; j < 3; j++)
                for (k = 0; k < 3; k++) Pf[j][k] = P[j][k] + 2.0 * g->cov_pair_rad2[j][k];
            P = (const double(*)[3])Pf;
        }
        if (!fold(est, apply, phi, P)) {
            est->n_samples++;
            return OSP_FLAG_PENDING;
        }
        if (decim) {
            apply = est->fold_valid;
            flags = est->fold_flags;
            P = (const double(*)[3])est->fold_cov_rad2;
        }
    }
    if (rec != NULL) rec->applied = 0;
    if (direct && !apply) memset(rec_dq, 0, 4 * sizeof(double)); /* not a rotation: the chain stays */
    if (apply) {
        double dq[4];
        if (decim)
            memcpy(dq, est->fold_quat, sizeof dq); /* the composed samples of the interval */
        else
            osp_quat_from_rotvec(phi, dq); /* eq. 8 */
        if (recording) {
            /* The blocked batch chains the increments itself (osp_block_chain). */
            memcpy(out_dq, dq, sizeof dq);
            if (rec != NULL && !direct) rec->applied = 1;
        } else {
            osp_chain_step(dq, est->quat);
        }
        if (est->with_cov) {
            /* P_C,n = Exp(phi) P_C,n-1 Exp(phi)^T + P_n - (A X + X^T A^T): the recursion of
             * solver.attitude_covariance's P_C,n = R_n (sum_k R_k^T Q_k R_k - cross) R_n^T. */
            double R[3][3], AX[3][3];
            int cross = 0;
            /* R is needed for the step of P_C (not when recording: the chain does it), the
             * rounding cross term past the first row and the calibration share. */
            if (!recording || (lay->any_rounding && est->prev_solved == 1 && !decim) || (lay->any_cal && !decim))
                osp_quat_to_matrix(dq, R);
            if (lay->any_rounding && g == NULL) g = mask == lay->full_mask ? &lay->full : memo_gain(est, mask);
            if (lay->any_rounding && est->prev_solved && !decim) {
                /* X = L_(n-1) S_e L_n^T: the rounding error e_(n-1) enters the previous
                 * increment with +, this one with - (a reading is e_n - e_(n-1)). */
                double X[3][3];
                if (est->prev_solved == 2) {
                    /* First sample: it carries e_1 only (zero remainder at the start), i.e.
                     * P_inc - L S_e L^T: X = L S_e L^T / 2 against A X + X^T A^T with A = I
                     * (as solver.rounding_cross's row 0; R_prev = R_0 there). */
                    for (j = 0; j < 3; j++)
                        for (k = 0; k < 3; k++) X[j][k] = 0.5 * g->cov_round_rad2[j][k];
                } else if (est->prev_mask == mask) {
                    memcpy(X, g->cov_round_rad2, sizeof X);
                } else {
                    const osp_gain *gp = est->prev_mask == lay->full_mask ? &lay->full
                                         : &est->memo[est->memo[0].mask == est->prev_mask ? 0 : 1];
                    /* X = sum over classes of Gp_c G_c^T / 12 (see osp_layout_gain). */
                    const int nr = 2 * lay->n_sensors;
                    int rc, m, q2;
                    memset(X, 0, sizeof X);
                    for (rc = 0; rc < nr; rc++) {
                        double Gp[3] = {0.0, 0.0, 0.0}, Gc[3] = {0.0, 0.0, 0.0};
                        if (lay->round_class[rc] != rc) continue;
                        for (q2 = rc; q2 < nr; q2++) {
                            if (lay->round_class[q2] != rc) continue;
                            for (m = 0; m < 3; m++) {
                                Gp[m] += lay->round_sign[q2] * gp->gain_rad_per_count[m][q2];
                                Gc[m] += lay->round_sign[q2] * g->gain_rad_per_count[m][q2];
                            }
                        }
                        for (j = 0; j < 3; j++)
                            for (m = 0; m < 3; m++) X[j][m] += Gp[j] * Gc[m] / 12.0;
                    }
                }
                for (j = 0; j < 3; j++)
                    for (k = 0; k < 3; k++)
                        AX[j][k] = est->prev_solved == 2 ? X[j][k]
                                                         : R[j][0] * X[0][k] + R[j][1] * X[1][k] + R[j][2] * X[2][k];
                cross = 1;
            }
            {
                /* Q_n = P_n - (A X + X^T A^T) (+ the shared rounding of equal readings): the
                 * increment's own term, summed before it is added to the propagated P_C, so that
                 * the blocked batch, which propagates the Q_n in order itself (osp_block_chain),
                 * gets these bits. */
                double Qs[3][3];
                /* Recording: straight into the caller's row (lcov, never P's storage). */
                double(*const Q)[3] = recording && out_q != NULL ? (double(*)[3])out_q : Qs;
                if (!cross && !(lay->any_pairs && !decim)) {
                    /* Neither term: the sums below with their zeros, (P + 0.0) + 0.0, which is
                     * P + 0.0 bit for bit (-0 becomes +0 either way). */
                    Q[0][0] = P[0][0] + 0.0;
                    Q[0][1] = Q[1][0] = P[0][1] + 0.0;
                    Q[0][2] = Q[2][0] = P[0][2] + 0.0;
                    Q[1][1] = P[1][1] + 0.0;
                    Q[1][2] = Q[2][1] = P[1][2] + 0.0;
                    Q[2][2] = P[2][2] + 0.0;
                } else {
                    for (j = 0; j < 3; j++)
                        for (k = j; k < 3; k++)
                            Q[j][k] = Q[k][j] = (P[j][k] + (cross ? -(AX[j][k] + AX[k][j]) : 0.0)) +
                                                (lay->any_pairs && !decim ? 2.0 * g->cov_pair_rad2[j][k] : 0.0);
                }
                if (!recording) osp_cov_step((const double(*)[3])R, est->cov_c_rad2, (const double(*)[3])Q);
            }
            if (lay->any_cal && !decim) {
                /* F <- Exp(phi) F + L J(phi) (solver.calibration_covariance). */
                const int np3 = 3 * lay->n_sensors;
                int col;
                if (g == NULL) g = mask == lay->full_mask ? &lay->full : memo_gain(est, mask);
                for (col = 0; col < np3; col++) {
                    const double f0 = est->cal_f[0][col], f1 = est->cal_f[1][col], f2 = est->cal_f[2][col];
                    for (j = 0; j < 3; j++) est->cal_f[j][col] = R[j][0] * f0 + R[j][1] * f1 + R[j][2] * f2;
                }
                for (i = 0; i < lay->n_sensors; i++) {
                    double hv[2], Jm[2][3];
                    int a, pp;
                    if (!((mask >> i) & 1u)) continue;
                    for (a = 0; a < 2; a++)
                        hv[a] = lay->sens_mm_per_rad[i][a][0] * phi[0] + lay->sens_mm_per_rad[i][a][1] * phi[1] +
                                lay->sens_mm_per_rad[i][a][2] * phi[2];
                    for (a = 0; a < 2; a++)
                        for (pp = 0; pp < 3; pp++) Jm[a][pp] = lay->cal_de[i][pp][a][0] * hv[0] + lay->cal_de[i][pp][a][1] * hv[1];
                    for (j = 0; j < 3; j++)
                        for (pp = 0; pp < 3; pp++)
                            est->cal_f[j][3 * i + pp] +=
                                g->gain_rad_per_count[j][2 * i] * Jm[0][pp] + g->gain_rad_per_count[j][2 * i + 1] * Jm[1][pp];
                }
            }
        }
        est->prev_mask = mask;
        est->prev_solved = 1;
    } else {
        /* Too few sensors: the increment is unknown. Flag it, carry on unturned. */
        flags |= OSP_FLAG_UNSOLVED;
        est->prev_solved = 0;
    }
    if (decim) {
        /* The output interval is complete: start the next one (the history carries on). */
        memset(est->fold_quat, 0, sizeof est->fold_quat);
        est->fold_quat[0] = 1.0;
        memset(est->fold_cov_rad2, 0, sizeof est->fold_cov_rad2);
        est->n_sub = est->fold_valid = 0;
        est->fold_flags = 0;
    } else if (coning) {
        est->n_sub = est->fold_valid = 0;
        est->fold_flags = 0;
        memset(est->fold_cov_rad2, 0, sizeof est->fold_cov_rad2);
    }
    /* An interval with an unsolved sample keeps what was measured of it in the chain, but its
     * increment is not known. */
    if (flags & OSP_FLAG_UNSOLVED) phi[0] = phi[1] = phi[2] = OSP_NAN;
    if (est->n_unsolved > 0 || (est->gap_sample != 0 && est->n_samples + 1 >= est->gap_sample))
        flags |= OSP_FLAG_AFTER_GAP; /* after an unsolved sample or a jump in t (osp_estimator_time) */
    if (flags & OSP_FLAG_UNSOLVED) est->n_unsolved++;
    est->n_samples++;
    if (direct) return flags;

    /* The reported covariance: the noise's and, with a calibration covariance, F S F^T. */
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) Pout[j][k] = est->cov_c_rad2[j][k];
    if (lay->any_cal && est->with_cov && lay->cal_full != NULL) {
        /* All of S, with the terms between sensors: Pout += F S F^T, F (3, 3N). */
        const int m = 3 * lay->n_sensors;
        double FS[3][3 * OSP_MAX_SENSORS];
        int m2, a;
        for (j = 0; j < 3; j++)
            for (a = 0; a < m; a++) {
                double fs = 0.0;
                for (m2 = 0; m2 < m; m2++) fs += est->cal_f[j][m2] * lay->cal_full[m2 * m + a];
                FS[j][a] = fs;
            }
        for (j = 0; j < 3; j++)
            for (k = j; k < 3; k++) {
                double acc = 0.0;
                for (a = 0; a < m; a++) acc += FS[j][a] * est->cal_f[k][a];
                Pout[j][k] += acc;
                if (k != j) Pout[k][j] += acc;
            }
    } else if (lay->any_cal && est->with_cov) {
        for (i = 0; i < lay->n_sensors; i++) {
            const double(*S)[3] = lay->cal_cov[i];
            double FS[3][3];
            int m;
            for (j = 0; j < 3; j++)
                for (k = 0; k < 3; k++)
                    FS[j][k] = est->cal_f[j][3 * i] * S[0][k] + est->cal_f[j][3 * i + 1] * S[1][k] +
                               est->cal_f[j][3 * i + 2] * S[2][k];
            for (j = 0; j < 3; j++)
                for (m = 0; m < 3; m++)
                    Pout[j][m] += FS[j][0] * est->cal_f[m][3 * i] + FS[j][1] * est->cal_f[m][3 * i + 1] +
                                  FS[j][2] * est->cal_f[m][3 * i + 2];
        }
    }
    osp_attitude_outputs(est->quat, (const double(*)[3])Pout, (flags & OSP_FLAG_UNSOLVED) != 0, want_euler, quat,
                         euler_deg, cov, sigma);
    return flags;
}

static unsigned step(osp_estimator *est, const double *c, uint32_t mask, const osp_solution *sol, int want_euler,
                     double *quat, double *euler_deg, double *phi, double *cov, double *sigma)
{
    return step_rec(est, c, mask, sol, want_euler, quat, euler_deg, phi, cov, sigma, NULL, NULL);
}

static uint32_t reading_mask(const osp_layout *lay, const double counts[])
{
    uint32_t mask = 0;
    int i;
    for (i = 0; i < lay->n_sensors; i++)
        if (fabs(counts[2 * i]) <= OSP_MAX_COUNT && fabs(counts[2 * i + 1]) <= OSP_MAX_COUNT) /* false for NaN */
            mask |= (uint32_t)1 << i;
    return mask;
}

unsigned osp_update_solved(osp_estimator *est, const double counts[], uint32_t mask, const osp_solution *sol,
                           osp_sample *out)
{
    osp_sample scratch;
    osp_sample *o = out != NULL ? out : &scratch;
    const int with_cov = est->with_cov, euler = est->with_euler;
    const int used = osp_popcount32(mask & est->layout->full_mask);
    double p_s[3];
    if (est->decimate > 1) {
        if (used < est->n_sub_used) est->n_sub_used = used;
        if (est->n_sub + 1 < est->decimate) {
            /* Not the last sample of the output interval: fold it, leave out alone. */
            return step(est, counts, mask, sol, 0, p_s, p_s, p_s, NULL, NULL);
        }
    }
    o->flags = step(est, counts, mask, sol, euler, o->quat, o->euler_deg, o->phi_rad,
                    with_cov ? (double *)o->cov_c_rad2 : NULL, with_cov && euler ? o->sigma_euler_deg : NULL);
    if (!with_cov) {
        memset(o->cov_c_rad2, 0, sizeof o->cov_c_rad2);
        memset(o->sigma_euler_deg, 0, sizeof o->sigma_euler_deg);
    }
    if (!euler) o->euler_deg[0] = o->euler_deg[1] = o->euler_deg[2] = OSP_NAN;
    if (!euler && with_cov) o->sigma_euler_deg[0] = o->sigma_euler_deg[1] = o->sigma_euler_deg[2] = OSP_NAN;
    o->n_used = used;
    if (est->decimate > 1) {
        o->n_used = est->n_sub_used; /* the fewest sensors over the output interval */
        est->n_sub_used = est->layout->n_sensors;
    }
    return o->flags;
}

unsigned osp_internal_step(osp_estimator *est, const double counts[], uint32_t mask, const osp_solution *sol,
                           int want_euler, double quat[4], double euler_deg[3], double phi_rad[3], double *cov,
                           double *sigma)
{
    return step(est, counts, mask, sol, want_euler, quat, euler_deg, phi_rad, cov, sigma);
}

unsigned osp_internal_record_step(osp_estimator *est, const double counts[], uint32_t mask, const osp_solution *sol,
                                  double dq[4], double *q_rad2, double phi_rad[3])
{
    return step_rec(est, counts, mask, sol, 0, NULL, NULL, phi_rad, NULL, NULL, dq, q_rad2);
}

uint32_t osp_internal_reading_mask(const osp_layout *lay, const double counts[]) { return reading_mask(lay, counts); }

unsigned osp_update_masked(osp_estimator *est, const double counts[], uint32_t mask, osp_sample *out)
{
    return osp_update_solved(est, counts, mask, NULL, out);
}

unsigned osp_update(osp_estimator *est, const double counts[], osp_sample *out)
{
    return osp_update_masked(est, counts, reading_mask(est->layout, counts), out);
}

size_t osp_run(osp_estimator *est, size_t n, const double *counts, double *quat, double *euler_deg,
               double *phi_rad, double *cov_c_rad2, double *sigma_euler_deg, int64_t *n_used, int64_t *flags)
{
    const size_t stride = 2 * (size_t)est->layout->n_sensors;
    const int want_euler = euler_deg != NULL;
    double q_s[4], e_s[3], p_s[3];
    size_t r, unsolved = 0;
    if (!est->with_cov) cov_c_rad2 = sigma_euler_deg = NULL;
    if (est->decimate > 1) {
        /* One output row per completed output interval, by the streaming call. */
        size_t o = 0;
        osp_sample out;
        const int with_cov = est->with_cov;
        for (r = 0; r < n; r++) {
            const unsigned f = osp_update(est, counts + r * stride, &out);
            if (f & OSP_FLAG_PENDING) continue;
            if (quat) memcpy(quat + 4 * o, out.quat, sizeof out.quat);
            if (euler_deg) memcpy(euler_deg + 3 * o, out.euler_deg, sizeof out.euler_deg);
            if (phi_rad) memcpy(phi_rad + 3 * o, out.phi_rad, sizeof out.phi_rad);
            if (cov_c_rad2 && with_cov) memcpy(cov_c_rad2 + 9 * o, out.cov_c_rad2, sizeof out.cov_c_rad2);
            if (sigma_euler_deg && with_cov) memcpy(sigma_euler_deg + 3 * o, out.sigma_euler_deg, sizeof out.sigma_euler_deg);
            if (n_used) n_used[o] = out.n_used;
            if (flags) flags[o] = (int64_t)f;
            unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
            o++;
        }
        return unsolved;
    }
    for (r = 0; r < n; r++) {
        const double *c = counts + r * stride;
        const uint32_t mask = reading_mask(est->layout, c);
        const unsigned f = step(est, c, mask, NULL, want_euler, quat ? quat + 4 * r : q_s, euler_deg ? euler_deg + 3 * r : e_s,
                                phi_rad ? phi_rad + 3 * r : p_s, cov_c_rad2 ? cov_c_rad2 + 9 * r : NULL,
                                sigma_euler_deg ? sigma_euler_deg + 3 * r : NULL);
        if (n_used) n_used[r] = osp_popcount32(mask);
        if (flags) flags[r] = (int64_t)f;
        unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
    }
    return unsolved;
}

/* ------------------------------------------------------------------ calibration */

int osp_rls_update(int p, double x[], double P[], const double A[], const double y[2], double w, double lambda)
{
    double PAt[OSP_RLS_MAX_PARAMS][2], AP[2][OSP_RLS_MAX_PARAMS], K[OSP_RLS_MAX_PARAMS][2];
    double S[2][2], det, Si[2][2], r0, r1;
    int i, j;
    if (p < 1 || p > OSP_RLS_MAX_PARAMS || !(lambda > 0.0 && lambda <= 1.0) || !(w >= 0.0) || !isfinite(w))
        return OSP_EINVAL;
    if (!isfinite(y[0]) || !isfinite(y[1])) return OSP_EINVAL;
    for (j = 0; j < 2 * p; j++)
        if (!isfinite(A[j])) return OSP_EINVAL;
    if (w > 0.0) {
        for (i = 0; i < p; i++) { /* P A^T and A P (P need not be exactly symmetric on entry) */
            PAt[i][0] = PAt[i][1] = AP[0][i] = AP[1][i] = 0.0;
            for (j = 0; j < p; j++) {
                PAt[i][0] += P[i * p + j] * A[j];
                PAt[i][1] += P[i * p + j] * A[p + j];
                AP[0][i] += A[j] * P[j * p + i];
                AP[1][i] += A[p + j] * P[j * p + i];
            }
        }
        S[0][0] = S[0][1] = S[1][0] = S[1][1] = 0.0;
        for (j = 0; j < p; j++) {
            S[0][0] += A[j] * PAt[j][0];
            S[0][1] += A[j] * PAt[j][1];
            S[1][0] += A[p + j] * PAt[j][0];
            S[1][1] += A[p + j] * PAt[j][1];
        }
        S[0][0] += lambda / w;
        S[1][1] += lambda / w;
        det = S[0][0] * S[1][1] - S[0][1] * S[1][0];
        if (!(S[0][0] > 0.0) || !(det > 0.0) || !isfinite(det)) return OSP_ESINGULAR;
        Si[0][0] = S[1][1] / det;
        Si[0][1] = -S[0][1] / det;
        Si[1][0] = -S[1][0] / det;
        Si[1][1] = S[0][0] / det;
        r0 = y[0];
        r1 = y[1];
        for (j = 0; j < p; j++) { /* innovation y - A x */
            r0 -= A[j] * x[j];
            r1 -= A[p + j] * x[j];
        }
        for (i = 0; i < p; i++) {
            K[i][0] = PAt[i][0] * Si[0][0] + PAt[i][1] * Si[1][0];
            K[i][1] = PAt[i][0] * Si[0][1] + PAt[i][1] * Si[1][1];
            x[i] += K[i][0] * r0 + K[i][1] * r1;
        }
        for (i = 0; i < p; i++)
            for (j = 0; j < p; j++) P[i * p + j] = (P[i * p + j] - (K[i][0] * AP[0][j] + K[i][1] * AP[1][j])) / lambda;
    } else {
        /* No information in this row: K = 0, only the forgetting. */
        for (i = 0; i < p * p; i++) P[i] /= lambda;
    }
    /* Symmetrise: rounding would otherwise let P drift from symmetric, and with forgetting
     * the drift grows. */
    for (i = 0; i < p; i++)
        for (j = i + 1; j < p; j++) P[i * p + j] = P[j * p + i] = 0.5 * (P[i * p + j] + P[j * p + i]);
    return OSP_OK;
}

int osp_rls_run(int p, double x[], double P[], size_t n, const double *A, const double *y, const double *w,
                double lambda, double *x_history, size_t *failed_at)
{
    size_t r;
    int j;
    if (p < 1 || p > OSP_RLS_MAX_PARAMS) {
        if (failed_at) *failed_at = 0;
        return OSP_EINVAL;
    }
    for (r = 0; r < n; r++) {
        const int st = osp_rls_update(p, x, P, A + r * 2 * (size_t)p, y + 2 * r, w[r], lambda);
        if (st != OSP_OK) {
            if (failed_at) *failed_at = r;
            return st;
        }
        if (x_history)
            for (j = 0; j < p; j++) x_history[r * (size_t)p + (size_t)j] = x[j];
    }
    if (failed_at) *failed_at = n;
    return OSP_OK;
}
