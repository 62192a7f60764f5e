/*
 * Unit tests of the C core against values known independently of it: quaternion
 * identities, hand-computed Euler angles, a noise-free round trip through the conventions' (docs/conventions.md)
 * measurement model (written out here from docs/conventions.md §2, not taken from the library), missing
 * and unobservable sensor patterns, and the RLS step against the closed-form weighted
 * least-squares solution. Run by tests/test_c_core.py (also under ASan/UBSan).
 *
 * Exit status 0 iff every check passed; each failure prints file:line and the values.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "optosphere.h"

#include "check.h"

/* ------------------------------------------------------------------ rotations */

static void test_quaternions(void)
{
    const double i[4] = {0, 1, 0, 0}, j[4] = {0, 0, 1, 0}, k[4] = {0, 0, 0, 1};
    double out[4], q[4], p[4], r[4], a[4], b[4];
    int n, m;
    /* Hamilton: i j = k, j k = i, k i = j, i i = -1 */
    osp_quat_multiply(i, j, out);
    CHECK(out[0] == 0 && out[1] == 0 && out[2] == 0 && out[3] == 1);
    osp_quat_multiply(j, k, out);
    CHECK(out[0] == 0 && out[1] == 1 && out[2] == 0 && out[3] == 0);
    osp_quat_multiply(k, i, out);
    CHECK(out[0] == 0 && out[1] == 0 && out[2] == 1 && out[3] == 0);
    osp_quat_multiply(i, i, out);
    CHECK(out[0] == -1 && out[1] == 0 && out[2] == 0 && out[3] == 0);

    /* 90 deg about z: (cos 45, 0, 0, sin 45); rotates e_x onto e_y (v_C = R v_S). */
    {
        const double phi[3] = {0, 0, PI / 2};
        double R[3][3];
        osp_quat_from_rotvec(phi, q);
        CHECK_CLOSE(q[0], sqrt(0.5), 2.3e-16); /* 2 ulp */
        CHECK_CLOSE(q[3], sqrt(0.5), 2.3e-16);
        CHECK(q[1] == 0 && q[2] == 0);
        osp_quat_to_matrix(q, R);
        CHECK_CLOSE(R[1][0], 1.0, 1e-15); /* R e_x = e_y */
        CHECK_CLOSE(R[0][1], -1.0, 1e-15);
    }

    for (n = 0; n < 200; n++) {
        double phi[3], R[3][3], v[3], qv[4], t[4], conj[4];
        for (m = 0; m < 3; m++) phi[m] = urand() * 2.0;
        osp_quat_from_rotvec(phi, q);
        CHECK_CLOSE(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3], 1.0, 1e-15); /* a few ulp */
        /* q (x) q* = 1 */
        conj[0] = q[0];
        conj[1] = -q[1];
        conj[2] = -q[2];
        conj[3] = -q[3];
        osp_quat_multiply(q, conj, out);
        CHECK_CLOSE(out[0], 1.0, 1e-15);
        CHECK_CLOSE(fabs(out[1]) + fabs(out[2]) + fabs(out[3]), 0.0, 1e-15);
        /* the matrix acts as q v q* */
        for (m = 0; m < 3; m++) v[m] = urand();
        qv[0] = 0;
        qv[1] = v[0];
        qv[2] = v[1];
        qv[3] = v[2];
        osp_quat_multiply(q, qv, t);
        osp_quat_multiply(t, conj, out);
        osp_quat_to_matrix(q, R);
        for (m = 0; m < 3; m++) CHECK_CLOSE(R[m][0] * v[0] + R[m][1] * v[1] + R[m][2] * v[2], out[m + 1], 1e-15);
        /* the rotation axis is fixed: R phi = phi */
        for (m = 0; m < 3; m++) CHECK_CLOSE(R[m][0] * phi[0] + R[m][1] * phi[1] + R[m][2] * phi[2], phi[m], 1e-14);
        /* associativity */
        for (m = 0; m < 4; m++) {
            p[m] = urand();
            r[m] = urand();
        }
        osp_quat_multiply(p, q, t);
        osp_quat_multiply(t, r, a);
        osp_quat_multiply(q, r, t);
        osp_quat_multiply(p, t, b);
        for (m = 0; m < 4; m++) CHECK_CLOSE(a[m], b[m], 1e-14);
    }

    /* On both sides of the 1e-4 rad switch to the series, x = sin(a/2) to 1 ulp: no step. */
    {
        const double below[3] = {0, 0, 1e-4 * (1 - 1e-12)}, above[3] = {0, 0, 1e-4}, tiny[3] = {0, 1e-9, 0};
        double qb[4], qa[4], qt[4];
        osp_quat_from_rotvec(below, qb);
        osp_quat_from_rotvec(above, qa);
        osp_quat_from_rotvec(tiny, qt);
        CHECK_CLOSE(qb[3], sin(0.5 * below[2]), 7e-21);
        CHECK_CLOSE(qa[3], sin(0.5e-4), 7e-21);
        CHECK(qt[2] == 0.5e-9 && qt[0] == 1.0);
    }
}

static void quat_from_euler_deg(double z, double y, double x, double q[4])
{
    const double qz[4] = {cos(z * PI / 360), 0, 0, sin(z * PI / 360)};
    const double qy[4] = {cos(y * PI / 360), 0, sin(y * PI / 360), 0};
    const double qx[4] = {cos(x * PI / 360), sin(x * PI / 360), 0, 0};
    double t[4];
    osp_quat_multiply(qz, qy, t); /* R = Rz Ry Rx */
    osp_quat_multiply(t, qx, q);
}

static void test_euler(void)
{
    double q[4], e[3];
    int n;
    quat_from_euler_deg(30, 20, 10, q);
    osp_quat_to_euler_zyx_deg(q, e);
    CHECK_CLOSE(e[0], 30, 1e-12);
    CHECK_CLOSE(e[1], 20, 1e-12);
    CHECK_CLOSE(e[2], 10, 1e-12);
    for (n = 0; n < 500; n++) {
        const double z = 179.9 * urand(), y = 89.9 * urand(), x = 179.9 * urand();
        quat_from_euler_deg(z, y, x, q);
        osp_quat_to_euler_zyx_deg(q, e);
        CHECK_CLOSE(e[0], z, 1e-9);
        CHECK_CLOSE(e[1], y, 1e-9);
        CHECK_CLOSE(e[2], x, 1e-9);
    }
    /* Half a turn about z is +180, never -180: the interval is (-180, 180]. */
    {
        const double qz[4] = {0, 0, 0, 1}, qmz[4] = {0, 0, 0, -1}, qx[4] = {0, 1, 0, 0};
        osp_quat_to_euler_zyx_deg(qz, e);
        CHECK(e[0] == 180.0 && e[1] == 0.0 && e[2] == 0.0);
        osp_quat_to_euler_zyx_deg(qmz, e);
        CHECK(e[0] == 180.0);
        osp_quat_to_euler_zyx_deg(qx, e);
        CHECK(e[2] == 180.0 && e[0] == 0.0);
    }
    /* Gimbal lock: psi_y = 90, psi_x = 0, the rotation about z goes to psi_z. asin near 1
     * turns a few ulp in R20 into ~sqrt(1e-15) rad = 2e-6 deg, hence the 1e-5 deg here. */
    quat_from_euler_deg(40, 90, 0, q);
    osp_quat_to_euler_zyx_deg(q, e);
    CHECK_CLOSE(e[1], 90, 1e-5);
    CHECK(e[2] == 0.0);
    CHECK_CLOSE(e[0], 40, 1e-6);
    /* Rz(z) Ry(+-90) Rx(x) = Rz(z -+ x) Ry(+-90): only z - x (z + x) is seen. */
    quat_from_euler_deg(25, 90, 15, q);
    osp_quat_to_euler_zyx_deg(q, e);
    CHECK_CLOSE(e[1], 90, 1e-5);
    CHECK(e[2] == 0.0);
    CHECK_CLOSE(e[0], 10, 1e-6);
    quat_from_euler_deg(25, -90, 15, q);
    osp_quat_to_euler_zyx_deg(q, e);
    CHECK_CLOSE(e[1], -90, 1e-5);
    CHECK(e[2] == 0.0);
    CHECK_CLOSE(e[0], 40, 1e-6);
}

/* ------------------------------------------------------------------ layouts */


/* Counts by docs/conventions.md §2, written out: d = phi x r, m = -[x.d, y.d],
 * m' = diag(kx, ky) [[cos, sin], [-sin, cos]] m, c = counts_per_mm m'. */
static void spec_counts(const osp_sensor *s, int n, const double phi[3], double *c)
{
    int i;
    for (i = 0; i < n; i++) {
        const double *r = s[i].position_mm;
        const double d[3] = {phi[1] * r[2] - phi[2] * r[1], phi[2] * r[0] - phi[0] * r[2], phi[0] * r[1] - phi[1] * r[0]};
        const double mx = -(s[i].x_axis[0] * d[0] + s[i].x_axis[1] * d[1] + s[i].x_axis[2] * d[2]);
        const double my = -(s[i].y_axis[0] * d[0] + s[i].y_axis[1] * d[1] + s[i].y_axis[2] * d[2]);
        const double th = s[i].misalignment_deg * PI / 180;
        c[2 * i] = s[i].counts_per_mm * s[i].scale[0] * (cos(th) * mx + sin(th) * my);
        c[2 * i + 1] = s[i].counts_per_mm * s[i].scale[1] * (-sin(th) * mx + cos(th) * my);
    }
}

static void test_layout_errors(void)
{
    osp_sensor s[8];
    osp_layout lay;
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 0, s) == OSP_EINVAL);
    CHECK(osp_layout_init(&lay, OSP_MAX_SENSORS + 1, s) == OSP_EINVAL);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    CHECK(lay.full.solved == 1 && lay.full_mask == 0xFFu);
    s[2].noise_mm = 0;
    CHECK(osp_layout_init(&lay, 8, s) == OSP_EINVAL);
    octant(s, 100);
    s[3].counts_per_mm = NAN;
    CHECK(osp_layout_init(&lay, 8, s) == OSP_EINVAL);
    octant(s, 100);
    s[1].y_axis[0] += 1e-3; /* not orthogonal to x any more */
    CHECK(osp_layout_init(&lay, 8, s) == OSP_EINVAL);
    octant(s, 100);
    /* One sensor sees two axes only: rotation about its radius is invisible. */
    CHECK(osp_layout_init(&lay, 1, s) == OSP_EUNOBSERVABLE);
    /* Two opposite sensors (s1 and s7) look along one line: still blind to that axis. */
    s[1] = s[6];
    CHECK(osp_layout_init(&lay, 2, s) == OSP_EUNOBSERVABLE);
}

static void test_gain(void)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_gain g;
    double info[3][3] = {{0}}, lmax;
    int i, a, j, k;
    octant(s, 100);
    s[0].misalignment_deg = 3.1;
    s[5].scale[0] = 1.02;
    s[6].noise_mm = 0.002;
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    /* L B = I over the sensors used (the WLS solution is exact for noise-free data), and
     * P (B^T W B) = I. Checked for the full and a partial pattern. */
    for (k = 0; k < 2; k++) {
        const uint32_t mask = k == 0 ? 0xFFu : 0x2Du; /* s1 s3 s4 s6 */
        osp_layout_gain(&lay, mask, &g);
        CHECK(g.solved == 1 && g.mask == mask);
        memset(info, 0, sizeof info);
        for (i = 0; i < 8; i++) {
            if (!((mask >> i) & 1)) continue;
            for (a = 0; a < 2; a++)
                for (j = 0; j < 3; j++) {
                    int l;
                    for (l = 0; l < 3; l++)
                        info[j][l] += lay.weight_per_count2[i] * lay.reading_counts_per_rad[i][a][j] *
                                      lay.reading_counts_per_rad[i][a][l];
                }
        }
        for (j = 0; j < 3; j++) {
            int l;
            for (l = 0; l < 3; l++) {
                double lb = 0, pi = 0;
                for (i = 0; i < 8; i++)
                    for (a = 0; a < 2; a++) lb += g.gain_rad_per_count[j][2 * i + a] * lay.reading_counts_per_rad[i][a][l];
                for (i = 0; i < 3; i++) pi += g.cov_rad2[j][i] * info[i][l];
                CHECK_CLOSE(lb, j == l ? 1.0 : 0.0, 1e-13);
                CHECK_CLOSE(pi, j == l ? 1.0 : 0.0, 1e-13);
                CHECK(g.cov_rad2[j][l] == g.cov_rad2[l][j]);
            }
        }
        for (i = 0; i < 8; i++) /* missing sensors have zero gain */
            if (!((mask >> i) & 1))
                for (j = 0; j < 3; j++) CHECK(g.gain_rad_per_count[j][2 * i] == 0 && g.gain_rad_per_count[j][2 * i + 1] == 0);
    }
    /* Octant, equal sensors: H_i^T H_i = r^2 (I - u_i u_i^T) and sum_i u_i u_i^T = 8/3 I, so
     * the information is isotropic, 16/3 r^2 / noise^2 I. */
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    lmax = 16.0 / 3.0 * 100.0 * 100.0 / (0.0009 * 0.0009);
    CHECK_CLOSE(lay.info_max_rad2inv / lmax, 1.0, 1e-13);
    /* One sensor alone never sees the rotation about its own radius. */
    for (i = 0; i < 8; i++) {
        osp_layout_gain(&lay, (uint32_t)1 << i, &g);
        CHECK(g.solved == 0 && g.cov_rad2[0][0] == 0 && g.gain_rad_per_count[0][2 * i] == 0);
    }
    osp_layout_gain(&lay, 0x41u, &g); /* s1 and s7 are antipodal: blind along their line */
    CHECK(g.solved == 0);
    osp_layout_gain(&lay, 0x03u, &g); /* s1 and s2: not on one line, all axes seen */
    CHECK(g.solved == 1);
    osp_layout_gain(&lay, 0u, &g);
    CHECK(g.solved == 0);
    /* The threshold itself: s1 + s7 are blind along u1 = (1,1,1)/sqrt(3); a ninth, noisy
     * sensor at s2's place adds w9 r^2 (1 - (u1.u2)^2) = 8/9 w9 r^2 along u1, so the pattern's
     * lambda_min / lambda_max(full) = (1/6) (noise / noise9)^2. A factor 3 either side of
     * OSP_SINGULAR_REL must flip the verdict. */
    if (OSP_MAX_SENSORS >= 9) {
        osp_sensor s9[9];
        int side;
        for (side = 0; side < 2; side++) {
            const double ratio = side == 0 ? 3e-10 : 1e-10 / 3.0; /* the contract: 1e-10 */
            octant(s9, 100);
            s9[8] = s9[1];
            s9[8].noise_mm = s9[0].noise_mm / sqrt(6.0 * ratio);
            CHECK(osp_layout_init(&lay, 9, s9) == OSP_OK);
            osp_layout_gain(&lay, 0x141u, &g); /* s1, s7, s9 */
            CHECK(g.solved == (side == 0));
        }
    }
}

/* ------------------------------------------------------------------ estimation */

static void test_round_trip(void)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator est;
    osp_sample out;
    double truth[4] = {1, 0, 0, 0}, c[16], phi[3], dq[4], t[4];
    int n, k, i;
    octant(s, 100);
    for (i = 0; i < 8; i++) { /* a calibrated instrument: misalignment and scale */
        s[i].misalignment_deg = 3.1 + 0.1 * i;
        s[i].scale[0] = 1.0 + 0.01 * (i - 4);
        s[i].scale[1] = 1.0 - 0.005 * i;
    }
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    osp_estimator_init(&est, &lay, 1);
    /* Random fixed-axis steps (the paper's motion): the increment is the integrated rate. */
    CHECK(osp_estimator_set_motion(&est, OSP_MOTION_FIXED_AXIS, 1) == OSP_OK);
    for (n = 0; n < 2000; n++) {
        for (k = 0; k < 3; k++) phi[k] = 0.01 * urand();
        spec_counts(s, 8, phi, c);
        {
            double pred[16]; /* the library's forward model is docs/conventions.md §2's */
            osp_layout_predict(&lay, phi, pred);
            for (k = 0; k < 16; k++) CHECK_CLOSE(pred[k], c[k], 1e-11 * fabs(c[k]) + 1e-13);
        }
        /* Sometimes one sensor missing (NaN), sometimes another (inf), sometimes both; the
         * two are never the same sensor ((n + 3) % 8 != n % 8). */
        if (n % 7 == 3) c[2 * (n % 8)] = NAN;
        if (n % 11 == 5) c[2 * ((n + 3) % 8) + 1] = INFINITY;
        osp_quat_from_rotvec(phi, dq);
        osp_quat_multiply(dq, truth, t);
        memcpy(truth, t, sizeof t);
        CHECK(osp_update(&est, c, &out) == 0);
        CHECK(out.n_used == 8 - (n % 7 == 3) - (n % 11 == 5));
        for (k = 0; k < 3; k++) CHECK_CLOSE(out.phi_rad[k], phi[k], 1e-15);
        CHECK(out.quat[0] >= 0);
    }
    {
        const double sign = truth[0] < 0 ? -1 : 1, nt = sqrt(truth[0] * truth[0] + truth[1] * truth[1] +
                                                             truth[2] * truth[2] + truth[3] * truth[3]);
        for (k = 0; k < 4; k++) CHECK_CLOSE(out.quat[k], sign * truth[k] / nt, 1e-12);
    }
    CHECK(est.n_samples == 2000);
    /* Covariance: after one sample from zero it is that sample's P (full pattern). */
    osp_estimator_init(&est, &lay, 1);
    for (k = 0; k < 3; k++) phi[k] = 0.005 * urand();
    spec_counts(s, 8, phi, c);
    osp_update(&est, c, &out);
    for (k = 0; k < 9; k++) CHECK_CLOSE(out.cov_c_rad2[k / 3][k % 3], lay.full.cov_rad2[k / 3][k % 3], 1e-30);
    /* ... and for no rotation, n samples add up to n P. */
    osp_estimator_init(&est, &lay, 1);
    memset(c, 0, sizeof c);
    for (n = 0; n < 10; n++) osp_update(&est, c, &out);
    for (k = 0; k < 9; k++) CHECK_CLOSE(out.cov_c_rad2[k / 3][k % 3] / 10, lay.full.cov_rad2[k / 3][k % 3], 1e-25);
    CHECK(out.quat[0] == 1 && out.euler_deg[0] == 0 && out.sigma_euler_deg[0] > 0);
    /* isotropic P for the uncalibrated octant: sigma_psi = sqrt(10 P00) in every angle */
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    osp_estimator_init(&est, &lay, 1);
    for (n = 0; n < 10; n++) osp_update(&est, c, &out);
    for (k = 0; k < 3; k++) CHECK_CLOSE(out.sigma_euler_deg[k], sqrt(10 * lay.full.cov_rad2[0][0]) * 180 / PI, 1e-15);
}

static void test_unsolved(void)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator est;
    osp_sample a, b;
    double c[16], phi[3] = {0.003, -0.002, 0.001}, before[4], cov_before[3][3];
    int k;
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    osp_estimator_init(&est, &lay, 1);
    spec_counts(s, 8, phi, c);
    osp_update(&est, c, &a);
    memcpy(before, est.quat, sizeof before);
    memcpy(cov_before, est.cov_c_rad2, sizeof cov_before);
    /* Only s1 has a reading: unsolved, NaN outputs, the state does not move. */
    for (k = 2; k < 16; k++) c[k] = NAN;
    CHECK(osp_update(&est, c, &b) == OSP_FLAG_UNSOLVED);
    CHECK(b.n_used == 1 && b.flags == OSP_FLAG_UNSOLVED);
    CHECK(isnan(b.quat[0]) && isnan(b.euler_deg[1]) && isnan(b.phi_rad[2]));
    CHECK(memcmp(before, est.quat, sizeof before) == 0);
    CHECK(memcmp(cov_before, est.cov_c_rad2, sizeof cov_before) == 0);
    CHECK(isfinite(b.sigma_euler_deg[0])); /* the chain's uncertainty is still known */
    /* No sensor at all: the same. Then a full row carries on from the same state, and says
     * that the chain now lacks the unsolved intervals' rotation. */
    for (k = 0; k < 16; k++) c[k] = NAN;
    CHECK(osp_update(&est, c, &b) == (OSP_FLAG_UNSOLVED | OSP_FLAG_AFTER_GAP) && b.n_used == 0);
    CHECK(est.n_unsolved == 2);
    spec_counts(s, 8, phi, c);
    CHECK(osp_update(&est, c, &b) == OSP_FLAG_AFTER_GAP);
    {
        double dq[4], q2[4];
        osp_quat_from_rotvec(phi, dq);
        osp_quat_multiply(dq, a.quat, q2);
        for (k = 0; k < 4; k++) CHECK_CLOSE(b.quat[k], q2[k], 1e-15);
    }
    /* Masked update: bits beyond N are ignored. */
    CHECK(osp_update_masked(&est, c, 0xFFFFFF00u, &b) == (OSP_FLAG_UNSOLVED | OSP_FLAG_AFTER_GAP) && b.n_used == 0);
    /* A count beyond a 32-bit register is no reading; the others solve the row. */
    spec_counts(s, 8, phi, c);
    c[0] = 1e308;
    c[1] = -1e308;
    CHECK(!(osp_update(&est, c, &b) & OSP_FLAG_UNSOLVED) && b.n_used == 7);
    /* Plausible counts, implausible motion (2e9 counts: thousands of radians in one sample):
     * unsolved, the state untouched. */
    memcpy(before, est.quat, sizeof before);
    for (k = 0; k < 16; k++) c[k] = (k % 3 ? 2e9 : -2e9);
    CHECK(osp_update(&est, c, &b) & OSP_FLAG_UNSOLVED);
    CHECK(memcmp(before, est.quat, sizeof before) == 0);
    /* reset refuses what is not an attitude or a covariance, and changes nothing then. */
    {
        const double bad_q[4] = {INFINITY, 0.0, 0.0, 0.0}, tiny_q[4] = {1e-200, 0.0, 0.0, 0.0};
        const double bad_P[3][3] = {{1.0, 2.0, 0.0}, {2.0, 1.0, 0.0}, {0.0, 0.0, 1.0}}; /* indefinite */
        const double asym_P[3][3] = {{1.0, 0.5, 0.0}, {0.0, 1.0, 0.0}, {0.0, 0.0, 1.0}};
        CHECK(osp_estimator_reset(&est, bad_q, NULL) == OSP_EINVAL);
        CHECK(memcmp(before, est.quat, sizeof before) == 0);
        CHECK(osp_estimator_reset(&est, NULL, bad_P) == OSP_EINVAL);
        CHECK(osp_estimator_reset(&est, NULL, asym_P) == OSP_EINVAL);
        CHECK(osp_estimator_reset(&est, tiny_q, NULL) == OSP_OK && est.quat[0] == 1.0);
    }
    CHECK(osp_estimator_reset(&est, NULL, NULL) == OSP_OK);
    CHECK(est.n_unsolved == 0);
}

/* osp_run == osp_update, bit for bit, whatever pattern sequence (the memo of the last
 * partial pattern must not change results); NULL outputs allowed. */
static void test_run_equals_update(void)
{
    enum { N = 300 };
    static double counts[N][16], quat[N][4], euler[N][3], phi[N][3], cov[N][9], sig[N][3];
    static int64_t used[N], flags[N];
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator e1, e2, e3;
    osp_sample o;
    double ph[3];
    int n, k;
    size_t unsolved;
    octant(s, 80);
    s[4].misalignment_deg = -2;
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    for (n = 0; n < N; n++) {
        for (k = 0; k < 3; k++) ph[k] = 0.01 * urand();
        spec_counts(s, 8, ph, counts[n]);
        for (k = 0; k < 8; k++)
            if (urand() > ((n / 20) % 2 ? -0.7 : 0.8)) counts[n][2 * k + (n & 1)] = NAN; /* 85% or 10% */
    }
    osp_estimator_init(&e1, &lay, 1);
    osp_estimator_init(&e2, &lay, 1);
    osp_estimator_init(&e3, &lay, 1);
    unsolved = osp_run(&e1, N, &counts[0][0], &quat[0][0], &euler[0][0], &phi[0][0], &cov[0][0], &sig[0][0], used, flags);
    osp_run(&e3, N, &counts[0][0], NULL, NULL, NULL, NULL, NULL, NULL, NULL);
    CHECK(unsolved > 10 && unsolved < N - 10);
    for (n = 0; n < N; n++) {
        osp_update(&e2, counts[n], &o);
        CHECK(memcmp(o.quat, quat[n], sizeof o.quat) == 0);
        CHECK(memcmp(o.euler_deg, euler[n], sizeof o.euler_deg) == 0);
        CHECK(memcmp(o.phi_rad, phi[n], sizeof o.phi_rad) == 0);
        CHECK(memcmp(o.cov_c_rad2, cov[n], sizeof cov[n]) == 0);
        CHECK(memcmp(o.sigma_euler_deg, sig[n], sizeof sig[n]) == 0);
        CHECK(o.n_used == used[n] && (int64_t)o.flags == flags[n]);
    }
    CHECK(memcmp(e1.quat, e2.quat, sizeof e1.quat) == 0 && memcmp(e1.quat, e3.quat, sizeof e1.quat) == 0);
}

/* ------------------------------------------------------------------ RLS */

/* Solve the symmetric positive definite system M x = b (p <= 8) by Gauss elimination. */
static void solve(int p, double M[8][8], double b[8], double x[8])
{
    int i, j, k;
    for (k = 0; k < p; k++)
        for (i = k + 1; i < p; i++) {
            const double f = M[i][k] / M[k][k];
            for (j = k; j < p; j++) M[i][j] -= f * M[k][j];
            b[i] -= f * b[k];
        }
    for (i = p - 1; i >= 0; i--) {
        double s = b[i];
        for (j = i + 1; j < p; j++) s -= M[i][j] * x[j];
        x[i] = s / M[i][i];
    }
}

/* RLS from (x0, P0) with forgetting lam equals the minimiser of
 * sum_k lam^(n-k) w_k |y_k - A_k x|^2 + lam^n (x - x0)^T P0^-1 (x - x0), P_n = M^-1. */
/* The motion models: a fixed-axis spin is exact under both; the continuous model corrects a
 * two-axis sequence by d_n x (c . history); decimation folds k samples into one output. */
static void test_motion(void)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator e1, e2;
    osp_sample o1, o2;
    double c[16], d[3] = {0.004, -0.002, 0.003}, d2[3] = {-0.001, 0.005, 0.002}, x[3];
    int n, k;
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    osp_estimator_init(&e1, &lay, 1);
    CHECK(e1.motion == OSP_MOTION_CONTINUOUS && e1.decimate == 1); /* the default: physical motion */
    CHECK(osp_estimator_set_motion(&e1, 2, 1) == OSP_EINVAL && osp_estimator_set_motion(&e1, 0, 0) == OSP_EINVAL);
    osp_layout_predict(&lay, d, c);
    for (n = 0; n < 50; n++) { /* a spin: all increments parallel, no correction */
        CHECK(osp_update(&e1, c, &o1) == 0);
        for (k = 0; k < 3; k++) CHECK_CLOSE(o1.phi_rad[k], d[k], 1e-17);
    }
    /* Two different increments: phi_2 = d2 + d2 x (d / 12). */
    osp_estimator_init(&e1, &lay, 1);
    osp_update(&e1, c, &o1);
    osp_layout_predict(&lay, d2, c);
    osp_update(&e1, c, &o1);
    x[0] = d2[1] * d[2] - d2[2] * d[1];
    x[1] = d2[2] * d[0] - d2[0] * d[2];
    x[2] = d2[0] * d[1] - d2[1] * d[0];
    for (k = 0; k < 3; k++) CHECK_CLOSE(o1.phi_rad[k], d2[k] + x[k] / 12.0, 1e-17);
    /* An unsolved sample restarts the history: the next increment is uncorrected. */
    for (k = 0; k < 16; k++) c[k] = NAN;
    CHECK(osp_update(&e1, c, &o1) & OSP_FLAG_UNSOLVED);
    osp_layout_predict(&lay, d, c);
    CHECK(osp_update(&e1, c, &o1) == OSP_FLAG_AFTER_GAP);
    for (k = 0; k < 3; k++) CHECK_CLOSE(o1.phi_rad[k], d[k], 1e-17);
    /* Decimation by 4: three pending calls, then the fold of the four (a spin: 4 d). */
    osp_estimator_init(&e2, &lay, 1);
    CHECK(osp_estimator_set_motion(&e2, OSP_MOTION_CONTINUOUS, 4) == OSP_OK);
    memset(&o2, 0, sizeof o2);
    for (n = 0; n < 3; n++) CHECK(osp_update(&e2, c, &o2) == OSP_FLAG_PENDING);
    CHECK(o2.quat[0] == 0.0); /* out is left alone while pending */
    CHECK(osp_update(&e2, c, &o2) == 0);
    for (k = 0; k < 3; k++) CHECK_CLOSE(o2.phi_rad[k], 4 * d[k], 1e-16);
    for (k = 0; k < 3; k++)
        for (n = 0; n < 3; n++) CHECK_CLOSE(o2.cov_c_rad2[k][n], 4 * lay.full.cov_rad2[k][n], 1e-12 * lay.full.cov_rad2[0][0]);
}

static void test_rls(void)
{
    enum { ROWS = 400 };
    static double A[ROWS * 2 * 8], y[ROWS][2], w[ROWS], hist[ROWS * 8];
#define AA(n, r, i) A[((n) * 2 + (r)) * p + (i)]
    const int ps[3] = {1, 3, 8};
    const double lams[2] = {1.0, 0.99};
    int t, l, n, i, j, r;
    for (t = 0; t < 3; t++) {
        for (l = 0; l < 2; l++) {
            const int p = ps[t];
            const double lam = lams[l], p0 = 10.0;
            double x[8] = {0}, P[64], M[8][8] = {{0}}, b[8] = {0}, xs[8], xtrue[8], xc[8], Pc[64];
            size_t failed;
            for (i = 0; i < p; i++) xtrue[i] = urand();
            for (n = 0; n < ROWS; n++) {
                for (r = 0; r < 2; r++) {
                    for (i = 0; i < p; i++) AA(n, r, i) = urand();
                    y[n][r] = 0.01 * urand();
                    for (i = 0; i < p; i++) y[n][r] += AA(n, r, i) * xtrue[i];
                }
                w[n] = n % 17 == 0 ? 0.0 : 0.5 + urand() * 0.4;
            }
            for (i = 0; i < p * p; i++) P[i] = (i % (p + 1) == 0) ? p0 : 0.0;
            /* closed form */
            for (i = 0; i < p; i++) M[i][i] = pow(lam, ROWS) / p0;
            for (n = 0; n < ROWS; n++) {
                const double f = pow(lam, ROWS - 1 - n) * w[n];
                for (r = 0; r < 2; r++)
                    for (i = 0; i < p; i++) {
                        b[i] += f * AA(n, r, i) * y[n][r];
                        for (j = 0; j < p; j++) M[i][j] += f * AA(n, r, i) * AA(n, r, j);
                    }
            }
            memcpy(xc, x, sizeof xc);
            memcpy(Pc, P, sizeof Pc);
            CHECK(osp_rls_run(p, x, P, ROWS, A, &y[0][0], w, lam, hist, &failed) == OSP_OK);
            CHECK(failed == ROWS);
            {
                double Mc[8][8];
                memcpy(Mc, M, sizeof Mc);
                solve(p, Mc, b, xs);
            }
            for (i = 0; i < p; i++) CHECK_CLOSE(x[i], xs[i], 1e-10);
            for (i = 0; i < p; i++) CHECK(hist[(ROWS - 1) * p + i] == x[i]);
            /* P M = I, and P is exactly symmetric */
            for (i = 0; i < p; i++)
                for (j = 0; j < p; j++) {
                    double s = 0;
                    int k;
                    for (k = 0; k < p; k++) s += P[i * p + k] * M[k][j];
                    CHECK_CLOSE(s, i == j ? 1.0 : 0.0, 1e-9);
                    CHECK(P[i * p + j] == P[j * p + i]);
                }
            /* the step by step calls give the same */
            for (n = 0; n < ROWS; n++) CHECK(osp_rls_update(p, xc, Pc, &AA(n, 0, 0), y[n], w[n], lam) == OSP_OK);
            CHECK(memcmp(xc, x, sizeof(double) * (size_t)p) == 0 && memcmp(Pc, P, sizeof(double) * (size_t)(p * p)) == 0);
        }
    }
    /* w = 0: x unchanged, P / lambda. Errors leave x and P untouched. */
    {
        double x[2] = {1, 2}, P[4] = {2, 0.5, 0.5, 1}, a[4] = {1, 0, 0, 1}, yy[2] = {5, 5};
        const double x0[2] = {1, 2}, P0[4] = {2, 0.5, 0.5, 1};
        CHECK(osp_rls_update(2, x, P, a, yy, 0.0, 0.5) == OSP_OK);
        CHECK(x[0] == 1 && x[1] == 2 && P[0] == 4 && P[1] == 1 && P[3] == 2);
        memcpy(x, x0, sizeof x);
        memcpy(P, P0, sizeof P);
        CHECK(osp_rls_update(0, x, P, a, yy, 1, 1) == OSP_EINVAL);
        CHECK(osp_rls_update(9, x, P, a, yy, 1, 1) == OSP_EINVAL);
        CHECK(osp_rls_update(2, x, P, a, yy, 1, 0.0) == OSP_EINVAL);
        CHECK(osp_rls_update(2, x, P, a, yy, 1, 1.5) == OSP_EINVAL);
        CHECK(osp_rls_update(2, x, P, a, yy, -1, 1) == OSP_EINVAL);
        yy[1] = NAN;
        CHECK(osp_rls_update(2, x, P, a, yy, 1, 1) == OSP_EINVAL);
        yy[1] = 5;
        P[0] = P[3] = -10; /* S = A P A^T + I negative definite */
        CHECK(osp_rls_update(2, x, P, a, yy, 1, 1) == OSP_ESINGULAR);
        CHECK(x[0] == 1 && x[1] == 2 && P[0] == -10);
        {
            const double rows[2][4] = {{1, 0, 0, 1}, {1, 0, 0, 1}}, ys[2][2] = {{1, 1}, {1, NAN}}, ws[2] = {1, 1};
            double xr[2] = {0, 0}, Pr[4] = {1, 0, 0, 1};
            size_t failed = 99;
            CHECK(osp_rls_run(2, xr, Pr, 2, &rows[0][0], &ys[0][0], ws, 1, NULL, &failed) == OSP_EINVAL);
            CHECK(failed == 1);
            CHECK_CLOSE(xr[0], 0.5, 1e-15); /* the first row was applied: x = P0 (P0 + I)^-1 y */
        }
    }
}

/* The time-gap rule (osp_estimator_time): a jump beyond 5 times the median of the intervals
 * before it marks that sample and every later one after-gap; jitter does not; a reset forgets. */
static void test_time_gap(void)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator est;
    osp_sample o;
    double c[16], phi[3] = {0.003, -0.002, 0.001}, t = 0.0;
    int k;
    octant(s, 100);
    CHECK(osp_layout_init(&lay, 8, s) == OSP_OK);
    osp_estimator_init(&est, &lay, 1);
    CHECK(est.gap_factor == OSP_GAP_FACTOR);
    spec_counts(s, 8, phi, c);
    for (k = 0; k < 30; k++) { /* 2 ms with +-40 % jitter: never a gap */
        t += 0.002 * (k % 2 ? 1.4 : 0.6);
        CHECK(osp_estimator_time(&est, t) == 0);
        CHECK(osp_update(&est, c, &o) == 0);
    }
    CHECK(osp_estimator_time(&est, t) == OSP_EINVAL); /* not increasing: not registered */
    CHECK(osp_estimator_time(&est, NAN) == OSP_EINVAL);
    t += 0.2; /* 100 rows lost */
    CHECK(osp_estimator_time(&est, t) == 1);
    CHECK(est.gap_sample == 31);
    CHECK(osp_update(&est, c, &o) == OSP_FLAG_AFTER_GAP);
    t += 0.002;
    CHECK(osp_estimator_time(&est, t) == 0);
    CHECK(osp_update(&est, c, &o) == OSP_FLAG_AFTER_GAP); /* and every later sample */
    CHECK(osp_estimator_reset(&est, NULL, NULL) == OSP_OK);
    CHECK(est.gap_sample == 0);
    CHECK(osp_update(&est, c, &o) == 0);
    /* The first intervals have no reference: fewer than 4 before a jump are not enough. */
    osp_estimator_init(&est, &lay, 0);
    for (k = 0; k < 4; k++) CHECK(osp_estimator_time(&est, k * 0.002) == 0);
    CHECK(osp_estimator_time(&est, 1.0) == 0); /* 3 intervals before it */
    osp_estimator_init(&est, &lay, 0);
    for (k = 0; k < 5; k++) CHECK(osp_estimator_time(&est, k * 0.002) == 0);
    CHECK(osp_estimator_time(&est, 1.0) == 1); /* 4 */
    osp_estimator_init(&est, &lay, 0);
    est.gap_factor = 0.0; /* off */
    for (k = 0; k < 6; k++) CHECK(osp_estimator_time(&est, k * 0.002) == 0);
    CHECK(osp_estimator_time(&est, 1.0) == 0 && est.gap_sample == 0);
}

/* The calibration's whole covariance (osp_layout_set_calibration_cov): without terms between
 * sensors it gives what the per-sensor blocks give; the terms between sensors add to it;
 * an asymmetric matrix is refused. */
static void test_calibration_cov_full(void)
{
    osp_sensor s[8];
    osp_layout a, b;
    osp_estimator ea, eb;
    osp_sample oa, ob;
    static double S[24 * 24];
    double c[16], phi[3] = {0.01, 0.02, -0.005};
    int i, j, k;
    octant(s, 100);
    for (i = 0; i < 8; i++) {
        memset(s[i].calibration_cov, 0, sizeof s[i].calibration_cov);
        s[i].calibration_cov[0][0] = 1e-4 * (i + 1); /* deg^2 */
        s[i].calibration_cov[1][1] = s[i].calibration_cov[2][2] = 1e-8;
    }
    CHECK(osp_layout_init(&a, 8, s) == OSP_OK);
    CHECK(osp_layout_init(&b, 8, s) == OSP_OK);
    memset(S, 0, sizeof S);
    for (i = 0; i < 8; i++)
        for (j = 0; j < 3; j++)
            for (k = 0; k < 3; k++) S[(3 * i + j) * 24 + 3 * i + k] = s[i].calibration_cov[j][k];
    CHECK(osp_layout_set_calibration_cov(&b, S) == OSP_OK && b.any_cal);
    osp_estimator_init(&ea, &a, 1);
    osp_estimator_init(&eb, &b, 1);
    spec_counts(s, 8, phi, c);
    for (k = 0; k < 20; k++) {
        osp_update(&ea, c, &oa);
        osp_update(&eb, c, &ob);
    }
    for (j = 0; j < 3; j++)
        for (k = 0; k < 3; k++) CHECK_CLOSE(ob.cov_c_rad2[j][k], oa.cov_c_rad2[j][k], 1e-12 * oa.cov_c_rad2[0][0]);
    /* theta of s1 and s2 fully correlated: their errors add, the 1-sigma grows. */
    S[0 * 24 + 3] = S[3 * 24 + 0] = sqrt(S[0] * S[3 * 24 + 3]);
    osp_estimator_init(&eb, &b, 1);
    for (k = 0; k < 20; k++) osp_update(&eb, c, &ob);
    CHECK(ob.cov_c_rad2[0][0] + ob.cov_c_rad2[1][1] + ob.cov_c_rad2[2][2] !=
          oa.cov_c_rad2[0][0] + oa.cov_c_rad2[1][1] + oa.cov_c_rad2[2][2]);
    S[0 * 24 + 3] = 0.0; /* asymmetric */
    CHECK(osp_layout_set_calibration_cov(&b, S) == OSP_EINVAL);
}

int main(void)
{
    CHECK(osp_max_sensors() == OSP_MAX_SENSORS);
    test_quaternions();
    test_euler();
    test_layout_errors();
    test_gain();
    test_round_trip();
    test_unsolved();
    test_run_equals_update();
    test_motion();
    test_time_gap();
    test_calibration_cov_full();
    test_rls();
    printf("%d checks, %d failures\n", checks, failures);
    return failures != 0;
}
