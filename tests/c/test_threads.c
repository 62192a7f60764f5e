/*
 * The header's "no globals, re-entrant" promise, checked under ThreadSanitizer: threads
 * that each own their structs run every entry point at the same time (thresholds by
 * osp_chi2_isf, layout, monitor, estimator, RLS), and each thread's results must equal
 * those of the same work done alone first. Before the fix osp_chi2_isf called lgamma,
 * which writes libm's global `signgam`: a data race TSan reports here.
 * Run by tests/test_c_core.py, built with -fsanitize=thread. Exit status 0 iff all pass.
 */
#define _POSIX_C_SOURCE 200112L
#include <pthread.h>

#include "osp_monitor.h"

#include "check.h"

#define N_THREADS 4
#define N_ROWS 300

typedef struct {
    int id;
    double thresholds[2 * OSP_MAX_SENSORS];
    double quat[4], chi2_sum, rls_x;
    uint32_t excluded_or;
} work_result;

/* Deterministic per-thread input (no shared generator: urand's state is a global). */
static double lcg(unsigned long long *s)
{
    *s = *s * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(*s >> 11) / 9007199254740992.0 - 0.5;
}

static void work(work_result *res)
{
    osp_sensor s[8];
    osp_layout lay;
    osp_estimator est;
    osp_monitor_config cfg;
    static osp_monitor mons[N_THREADS + 1]; /* one per thread (too big for a thread stack) */
    osp_monitor *mon = &mons[res->id];
    osp_sample out;
    osp_decision dec;
    unsigned long long seed = 12345u + (unsigned long long)res->id;
    double counts[16], phi[3], x[2] = {0.0, 0.0}, P[4] = {1e3, 0.0, 0.0, 1e3};
    int r, j;
    const double p_fa = res->id % 2 ? 1e-4 : 1e-3;
    osp_monitor_config_init(&cfg, p_fa, 1e-3);
    for (j = 0; j < 2 * OSP_MAX_SENSORS; j++) res->thresholds[j] = cfg.chi2_threshold[j];
    octant(s, 100.0);
    osp_layout_init(&lay, 8, s);
    osp_monitor_init(mon, &lay, &cfg);
    osp_estimator_init(&est, &lay, 1);
    res->chi2_sum = 0.0;
    res->excluded_or = 0;
    for (r = 0; r < N_ROWS; r++) {
        const double A[4] = {lcg(&seed), lcg(&seed), lcg(&seed), lcg(&seed)}, y[2] = {A[0] + 2 * A[1], A[2] + 2 * A[3]};
        for (j = 0; j < 3; j++) phi[j] = 0.01 * lcg(&seed);
        osp_layout_predict(&lay, phi, counts);
        for (j = 0; j < 16; j++) counts[j] += 0.5 * lcg(&seed);
        if (r > 100 && r < 200) counts[6] = counts[7] = 0.0; /* s4 stuck: the monitor works */
        osp_update_monitored(&est, mon, counts, NULL, &out, &dec);
        res->chi2_sum += dec.chi2;
        res->excluded_or |= dec.excluded;
        osp_rls_update(2, x, P, A, y, 1e4, 1.0);
    }
    for (j = 0; j < 4; j++) res->quat[j] = out.quat[j];
    res->rls_x = x[1];
}

static void *thread_main(void *arg)
{
    work((work_result *)arg);
    return NULL;
}

int main(void)
{
    static work_result alone[N_THREADS], together[N_THREADS];
    pthread_t th[N_THREADS];
    int t, j;
    (void)urand; /* check.h's generator has a global state: each thread uses its own lcg */
    for (t = 0; t < N_THREADS; t++) {
        alone[t].id = together[t].id = t;
        work(&alone[t]);
    }
    for (t = 0; t < N_THREADS; t++) CHECK(pthread_create(&th[t], NULL, thread_main, &together[t]) == 0);
    for (t = 0; t < N_THREADS; t++) CHECK(pthread_join(th[t], NULL) == 0);
    for (t = 0; t < N_THREADS; t++) {
        for (j = 1; j < 2 * OSP_MAX_SENSORS; j++) CHECK(together[t].thresholds[j] == alone[t].thresholds[j]);
        for (j = 0; j < 4; j++) CHECK(together[t].quat[j] == alone[t].quat[j]);
        CHECK(together[t].chi2_sum == alone[t].chi2_sum && together[t].rls_x == alone[t].rls_x);
        CHECK(together[t].excluded_or == alone[t].excluded_or && alone[t].excluded_or == 8u); /* s4 caught */
        CHECK_CLOSE(alone[t].rls_x, 2.0, 1e-3);
    }
    CHECK(alone[0].thresholds[5] != alone[1].thresholds[5]); /* the threads did different work */
    printf("%d checks, %d failures\n", checks, failures);
    return failures != 0;
}
