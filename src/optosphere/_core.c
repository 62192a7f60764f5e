/*
 * optosphere._core: the CPython binding of the C99 core in csrc/ (compiled from the same
 * sources as the firmware library; see docs/c-core.md for why it is built this way).
 *
 * Arrays cross the boundary through the buffer protocol only (no NumPy C API): the module
 * needs nothing but CPython's headers to build, and it uses the stable ABI (Py_LIMITED_API
 * 3.11), so one compiled module serves every CPython >= 3.11. The Python side
 * (optosphere/core.py) allocates the output arrays and validates shapes; this file checks
 * again (dtype, contiguity, sizes) because a wrong buffer here would be memory corruption.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "optosphere.h"
#include "osp_batch.h"
#include "osp_internal.h"
#include "osp_monitor.h"

#if !defined(_WIN32)
#include <pthread.h>
#define OSP_THREADS 1
#else
#define OSP_THREADS 0 /* no pthreads: every batch runs on one core */
#endif

typedef struct {
    PyObject_HEAD
    osp_layout layout;
    osp_estimator est;
    osp_sample out; /* the last sample, for the properties */
    osp_monitor *mon; /* NULL without monitoring (PyMem: ~390 KB with the window ring and pattern cache) */
    osp_decision dec; /* the monitor's decision of the last sample */
    int initialised;
    int busy; /* a batch runs without the GIL: refuse concurrent calls */
    int threads; /* threads of a batch: 1 is the plain sequential loop (osp_run*) */
    double *cal_full; /* PyMem copy of the (3N, 3N) calibration covariance the layout refers to, or NULL */
} EstimatorObject;

/* ------------------------------------------------------------------ buffers */

static int is_f64(const Py_buffer *v)
{
    const char *f = v->format;
    if (v->itemsize != 8 || f == NULL) return 0;
    if (f[0] == '@' || f[0] == '=') f++;
#if PY_LITTLE_ENDIAN
    else if (f[0] == '<') f++;
#else
    else if (f[0] == '>') f++;
#endif
    return f[0] == 'd' && f[1] == '\0';
}

static int is_i64(const Py_buffer *v)
{
    const char *f = v->format;
    if (v->itemsize != 8 || f == NULL) return 0;
    if (f[0] == '@' || f[0] == '=') f++;
    return (f[0] == 'q' || f[0] == 'l') && f[1] == '\0';
}

/* A C-contiguous buffer of `count` float64 (writable if asked); raises ValueError naming it. */
static int get_f64(PyObject *obj, Py_buffer *v, Py_ssize_t count, int writable, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) return -1;
    if (!is_f64(v) || v->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must be %zd contiguous float64 values", name, count);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

static int get_i64(PyObject *obj, Py_buffer *v, Py_ssize_t count, const char *name)
{
    if (PyObject_GetBuffer(obj, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) return -1;
    if (!is_i64(v) || v->len != count * 8) {
        PyErr_Format(PyExc_ValueError, "%s must be %zd contiguous int64 values", name, count);
        PyBuffer_Release(v);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ Estimator */

static int Estimator_init(EstimatorObject *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"position_mm", "x_axis", "y_axis", "counts_per_mm", "noise_mm",
                             "misalignment_deg", "scale", "uncertainty", "rounding", "calibration_cov", NULL};
    PyObject *o[7], *ro = NULL, *cco = NULL;
    Py_buffer v[7];
    double *full = NULL;
    int uncertainty = 1, k, i, st, n;
    osp_sensor sensors[OSP_MAX_SENSORS];
    const char *names[7] = {"position_mm", "x_axis", "y_axis", "counts_per_mm", "noise_mm", "misalignment_deg", "scale"};
    const int per[7] = {3, 3, 3, 1, 1, 1, 2};
    Py_ssize_t len0;

    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "Estimator is in use by another thread");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOO|pOO", kwlist, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5],
                                     &o[6], &uncertainty, &ro, &cco))
        return -1;
    /* The sensor count comes from counts_per_mm. */
    if (PyObject_GetBuffer(o[3], &v[3], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    len0 = v[3].len / 8;
    PyBuffer_Release(&v[3]);
    if (len0 < 1 || len0 > OSP_MAX_SENSORS) {
        PyErr_Format(PyExc_ValueError, "the C core takes 1 to %d sensors, got %zd", OSP_MAX_SENSORS, len0);
        return -1;
    }
    n = (int)len0;
    for (k = 0; k < 7; k++) {
        if (get_f64(o[k], &v[k], (Py_ssize_t)n * per[k], 0, names[k]) < 0) {
            while (--k >= 0) PyBuffer_Release(&v[k]);
            return -1;
        }
    }
    for (i = 0; i < n; i++) {
        const double *p = (const double *)v[0].buf + 3 * i, *x = (const double *)v[1].buf + 3 * i,
                     *y = (const double *)v[2].buf + 3 * i;
        osp_sensor *s = &sensors[i];
        memcpy(s->position_mm, p, sizeof s->position_mm);
        memcpy(s->x_axis, x, sizeof s->x_axis);
        memcpy(s->y_axis, y, sizeof s->y_axis);
        s->counts_per_mm = ((const double *)v[3].buf)[i];
        s->noise_mm = ((const double *)v[4].buf)[i];
        s->misalignment_deg = ((const double *)v[5].buf)[i];
        s->scale[0] = ((const double *)v[6].buf)[2 * i];
        s->scale[1] = ((const double *)v[6].buf)[2 * i + 1];
        s->rounding = 0;
        memset(s->calibration_cov, 0, sizeof s->calibration_cov);
    }
    for (k = 0; k < 7; k++) PyBuffer_Release(&v[k]);
    if (ro != NULL && ro != Py_None) {
        /* rounding: N values, nonzero = whole counts with the remainder carried. */
        Py_buffer rv;
        if (get_f64(ro, &rv, (Py_ssize_t)n, 0, "rounding") < 0) return -1;
        for (i = 0; i < n; i++) sensors[i].rounding = ((const double *)rv.buf)[i] != 0.0;
        PyBuffer_Release(&rv);
    }
    if (cco != NULL && cco != Py_None) {
        /* calibration_cov: N 3x3 covariances of (misalignment_deg, kx, ky), or all of them
         * (3N x 3N, with the terms between sensors). */
        Py_buffer cv;
        if (PyObject_GetBuffer(cco, &cv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
        if (n > 1 && is_f64(&cv) && cv.len == (Py_ssize_t)n * n * 9 * 8) {
            full = PyMem_Malloc((size_t)n * n * 9 * sizeof(double));
            if (full == NULL) {
                PyBuffer_Release(&cv);
                PyErr_NoMemory();
                return -1;
            }
            memcpy(full, cv.buf, (size_t)n * n * 9 * sizeof(double));
            PyBuffer_Release(&cv);
        } else {
            PyBuffer_Release(&cv);
            if (get_f64(cco, &cv, (Py_ssize_t)n * 9, 0, "calibration_cov") < 0) return -1;
            for (i = 0; i < n; i++) memcpy(sensors[i].calibration_cov, (const double *)cv.buf + 9 * i, 9 * sizeof(double));
            PyBuffer_Release(&cv);
        }
    }
    /* __init__ may run again on a live object: until it succeeds, the object is unusable
     * (osp_layout_init clears the layout first, and the old monitor points at it). */
    self->initialised = 0;
    PyMem_Free(self->mon);
    self->mon = NULL;
    st = osp_layout_init(&self->layout, n, sensors);
    PyMem_Free(self->cal_full); /* the layout was cleared: nothing refers to the old copy */
    self->cal_full = full;
    if (st == OSP_OK && full != NULL && osp_layout_set_calibration_cov(&self->layout, full) != OSP_OK) st = OSP_EINVAL;
    if (st == OSP_EINVAL) {
        PyErr_SetString(PyExc_ValueError, "invalid layout (non-finite values, non-positive resolution or noise, "
                                          "or axes not orthogonal)");
        return -1;
    }
    if (st == OSP_EUNOBSERVABLE) {
        PyErr_SetString(PyExc_ValueError, "the layout cannot observe all three rotation axes");
        return -1;
    }
    osp_estimator_init(&self->est, &self->layout, uncertainty);
    PyMem_Free(self->mon); /* __init__ again: monitoring is set up again by _set_monitor */
    self->mon = NULL;
    memset(&self->dec, 0, sizeof self->dec);
    memset(&self->out, 0, sizeof self->out);
    self->out.quat[0] = 1.0;
    if (self->threads < 1) self->threads = 1;
    self->initialised = 1;
    return 0;
}

static void Estimator_dealloc(EstimatorObject *self)
{
    PyTypeObject *tp = Py_TYPE((PyObject *)self);
    freefunc tp_free = (freefunc)PyType_GetSlot(tp, Py_tp_free);
    PyMem_Free(self->mon);
    PyMem_Free(self->cal_full);
    tp_free((PyObject *)self);
    Py_DECREF(tp); /* heap type */
}

static int check_ready(EstimatorObject *self)
{
    if (!self->initialised) {
        PyErr_SetString(PyExc_RuntimeError, "Estimator.__init__ was not called");
        return -1;
    }
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "Estimator is in use by another thread");
        return -1;
    }
    return 0;
}

/* Counts of one row: the fast path takes a C-contiguous float64 (N, 2) buffer directly;
 * anything else (lists, int arrays, strided views) goes through numpy.ascontiguousarray. */
/* squal of one row for the monitor: None or n float64 values (any sequence numpy takes). */
static int get_squal_row(PyObject *obj, Py_buffer *v, PyObject **conv, int n)
{
    *conv = NULL;
    if (PyObject_GetBuffer(obj, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        if (is_f64(v) && v->len == 8 * (Py_ssize_t)n) return 0;
        PyBuffer_Release(v);
    }
    PyErr_Clear();
    {
        PyObject *np = PyImport_ImportModule("numpy");
        if (np == NULL) return -1;
        *conv = PyObject_CallMethod(np, "ascontiguousarray", "Os", obj, "float64");
        Py_DECREF(np);
    }
    if (*conv == NULL) return -1;
    if (PyObject_GetBuffer(*conv, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
        Py_CLEAR(*conv);
        return -1;
    }
    if (v->len != 8 * (Py_ssize_t)n) {
        PyErr_Format(PyExc_ValueError, "squal must have %d values", n);
        PyBuffer_Release(v);
        Py_CLEAR(*conv);
        return -1;
    }
    return 0;
}

static PyObject *Estimator_update(EstimatorObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Py_buffer v, sv;
    PyObject *conv = NULL, *sconv = NULL, *row;
    const int n = self->layout.n_sensors;
    int got, have_s = 0;
    if (nargs < 1 || nargs > 2) {
        PyErr_SetString(PyExc_TypeError, "update(counts_row, squal=None) takes 1 or 2 positional arguments");
        return NULL;
    }
    row = args[0];
    if (check_ready(self) < 0) return NULL;
    got = PyObject_GetBuffer(row, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0;
    if (got && !is_f64(&v)) {
        PyBuffer_Release(&v);
        got = 0;
    }
    if (!got) {
        PyObject *np;
        PyErr_Clear();
        np = PyImport_ImportModule("numpy");
        if (np == NULL) return NULL;
        conv = PyObject_CallMethod(np, "ascontiguousarray", "Os", row, "float64");
        Py_DECREF(np);
        if (conv == NULL) return NULL;
        if (PyObject_GetBuffer(conv, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            Py_DECREF(conv);
            return NULL;
        }
    }
    if (v.ndim != 2 || v.shape[0] != n || v.shape[1] != 2) {
        PyErr_Format(PyExc_ValueError, "counts_row must have shape (%d, 2)", n);
        PyBuffer_Release(&v);
        Py_XDECREF(conv);
        return NULL;
    }
    if (nargs == 2 && args[1] != Py_None && self->mon != NULL) {
        if (get_squal_row(args[1], &sv, &sconv, n) < 0) {
            PyBuffer_Release(&v);
            Py_XDECREF(conv);
            return NULL;
        }
        have_s = 1;
    }
    if (self->mon != NULL)
        got = osp_update_monitored(&self->est, self->mon, (const double *)v.buf, have_s ? (const double *)sv.buf : NULL,
                                   &self->out, &self->dec);
    else
        got = osp_update(&self->est, (const double *)v.buf, &self->out);
    PyBuffer_Release(&v);
    Py_XDECREF(conv);
    if (have_s) {
        PyBuffer_Release(&sv);
        Py_XDECREF(sconv);
    }
    if ((unsigned)got & OSP_FLAG_PENDING) Py_RETURN_NONE; /* decimating: the output interval goes on */
    return Py_BuildValue("(dddd)", self->out.quat[0], self->out.quat[1], self->out.quat[2], self->out.quat[3]);
}


/* ------------------------------------------------------------------ blocked, threaded batch */

/* Rows per block and blocks per round of the threaded batch (csrc/osp_batch.h). Fixed, not
 * derived from the thread count: the block boundaries decide the rounding of the chain, so
 * any number of threads > 1 gives the same bits. The boundaries are at whole multiples of
 * the block (rounded up to whole output intervals when decimating) counted from the
 * estimator's start, not from the batch's: a log in pieces of whole blocks has the block
 * boundaries of one piece. A round holds one monitor and one estimator per block (the
 * monitor ~390 KB, most of it the 256-slot pattern cache and the 256-row ring, of which a
 * block touches its patterns and window + 1 rows): 32 blocks bound that to ~13 MB. */
#define ROUND_BLOCKS 32
static size_t block_rows = 8192;
static size_t round_blocks = ROUND_BLOCKS;

typedef struct {
    EstimatorObject *self;
    const double *counts, *squal;
    const unsigned char *restart;
    double *quat, *euler, *phi, *cov, *sigma, *chi2;
    int64_t *n_used, *flags, *dofs, *excl;
    size_t n;        /* input rows */
    size_t K;        /* decimation */
    size_t n_sub0;   /* samples of the pending output interval at the batch's start */
    size_t B;        /* rows per block, a whole number of output intervals */
    size_t first;    /* start of block 1 (block 0 is [0, first)) */
    size_t lead;     /* rows a speculative start reads before its block */
    size_t n_blocks_all;
    /* the round */
    size_t first_block;           /* global index of the round's block 0 */
    size_t n_blocks;              /* blocks in the round */
    osp_monitor *mons;            /* n_blocks (NULL without monitoring) */
    unsigned char mon_fresh[ROUND_BLOCKS]; /* mons[b] not yet used: its pattern cache is garbage */
    osp_estimator *ests;          /* n_blocks: each block's estimator, its state at the block's end */
    osp_estimator *specs;         /* n_blocks: the speculative start's coning history */
    const osp_monitor *start_mon; /* the true monitor at the round's start */
    const osp_estimator *start_est; /* the true estimator (history, pending interval) there */
    size_t unsolved[ROUND_BLOCKS], n_out[ROUND_BLOCKS], out0[ROUND_BLOCKS];
    size_t unresolved[ROUND_BLOCKS]; /* phase 3: the block's output rows flagged unresolved */
    size_t unresolved_all;           /* all rounds' */
    int gap[ROUND_BLOCKS];
    unsigned char done1[ROUND_BLOCKS]; /* the block's phase 1 is done (its in-order pass may start) */
#if OSP_THREADS
    pthread_mutex_t lock;
    pthread_cond_t cond;   /* any of the counters below moved */
    unsigned long round;   /* rounds started (the workers start on a new one) */
    int quit;              /* the batch is done: the workers end */
    int idle;              /* workers done with the current round */
#endif
    size_t next;    /* phase 1: the next block to take */
    size_t next3;   /* phase 3: the next block whose outputs to take */
    size_t chained; /* blocks whose chain is done (their outputs may start) */
} batch_job;

/* Input rows [*s, *e) of the round's block b. */
static void block_span(const batch_job *j, size_t b, size_t *s, size_t *e)
{
    const size_t g = j->first_block + b;
    *s = g == 0 ? 0 : j->first + (g - 1) * j->B;
    *e = j->first + g * j->B;
    if (*e > j->n) *e = j->n;
}

/* Phase 1 of block b: its own pass from the true monitor and estimator state `from_mon`,
 * `from_est` (NULL: the speculative start of osp_block_start). */
static void block_local(batch_job *j, size_t b, const osp_monitor *from_mon, const osp_estimator *from_est)
{
    EstimatorObject *self = j->self;
    const size_t N = (size_t)self->layout.n_sensors, stride = 2 * N;
    size_t s, e, o;
    osp_estimator *est = &j->ests[b];
    osp_monitor *mon = j->mons != NULL ? &j->mons[b] : NULL;
    const int fresh = mon != NULL && j->mon_fresh[b]; /* its first copy empties its pattern cache */
    j->mon_fresh[b] = 0;
    block_span(j, b, &s, &e);
    o = (j->n_sub0 + s) / j->K; /* its first output row */
    j->out0[b] = o;
    osp_estimator_init(est, &self->layout, self->est.with_cov);
    osp_estimator_set_motion(est, self->est.motion, self->est.decimate);
    if (from_est != NULL) {
        if (mon != NULL) osp_block_copy_monitor(mon, from_mon, fresh);
        osp_block_take_history(est, from_est);
    } else {
        const size_t L = j->lead; /* <= s: block 1 starts at or after it */
        if (mon != NULL) osp_block_copy_monitor(mon, j->start_mon, fresh); /* the layout and settings; the state is reset */
        osp_block_start(est, mon, L, j->counts + (s - L) * stride, j->squal ? j->squal + (s - L) * N : NULL,
                        j->restart ? j->restart + (s - L) : NULL);
        osp_block_take_history(&j->specs[b], est);
    }
    j->unsolved[b] = osp_block_local(est, mon, e - s, j->counts + s * stride, j->squal ? j->squal + s * N : NULL,
                                     j->restart ? j->restart + s : NULL, j->quat + 4 * o, j->phi + 3 * o,
                                     j->cov ? j->cov + 9 * o : NULL, j->n_used + o, j->flags + o,
                                     j->chi2 ? j->chi2 + o : NULL, j->dofs ? j->dofs + o : NULL,
                                     j->excl ? j->excl + o : NULL, &j->n_out[b]);
}

/* Phase 1 of the round's block b: its own pass (block 0 from the true state, the others
 * from the speculative start). */
static void block_first(batch_job *j, size_t b)
{
    if (b == 0)
        block_local(j, b, j->start_mon, j->start_est);
    else
        block_local(j, b, NULL, NULL);
}

/* Phase 3 of the round's block b, once its chain is done: the rows' outputs. */
static void block_outputs(batch_job *j, size_t b)
{
    if (j->n_out[b] > 0) {
        const size_t o = j->out0[b];
        size_t r, u = 0;
        osp_block_outputs(j->n_out[b], j->gap[b], j->quat + 4 * o, j->cov ? j->cov + 9 * o : NULL,
                          j->euler ? j->euler + 3 * o : NULL, j->sigma ? j->sigma + 3 * o : NULL, j->flags + o);
        /* The unresolved rows counted here, in parallel, while the block's flags are in cache
         * (the warning of too many; a NumPy pass over all flags on one core afterwards). */
        for (r = 0; r < j->n_out[b]; r++) u += (j->flags[o + r] & OSP_FLAG_UNRESOLVED) != 0;
        j->unresolved[b] = u;
    }
}

static void in_order(EstimatorObject *self, batch_job *j, size_t b, double q[4], double P[9], size_t *unsolved);

/* One round on this thread, beside the others: phase 1 of the blocks not yet taken; then
 * (the main thread: `is_main` nonzero) the in-order pass, each block as soon as its own phase 1
 * is done (the other threads may still be in theirs: no barrier between the phases); then
 * the outputs of the blocks whose chain is done. A thread waits only for what it needs next. */
static void round_work(EstimatorObject *self, batch_job *j, int is_main, double q[4], double P[9], size_t *unsolved)
{
    size_t b;
#if OSP_THREADS
    for (;;) {
        pthread_mutex_lock(&j->lock);
        b = j->next++;
        pthread_mutex_unlock(&j->lock);
        if (b >= j->n_blocks) break;
        block_first(j, b);
        pthread_mutex_lock(&j->lock);
        j->done1[b] = 1;
        pthread_cond_broadcast(&j->cond);
        pthread_mutex_unlock(&j->lock);
    }
    if (is_main)
        for (b = 0; b < j->n_blocks; b++) {
            pthread_mutex_lock(&j->lock);
            while (!j->done1[b]) pthread_cond_wait(&j->cond, &j->lock);
            pthread_mutex_unlock(&j->lock);
            in_order(self, j, b, q, P, unsolved);
            pthread_mutex_lock(&j->lock);
            j->chained = b + 1;
            pthread_cond_broadcast(&j->cond);
            pthread_mutex_unlock(&j->lock);
        }
    for (;;) {
        pthread_mutex_lock(&j->lock);
        b = j->next3++;
        while (b < j->n_blocks && j->chained <= b) pthread_cond_wait(&j->cond, &j->lock);
        pthread_mutex_unlock(&j->lock);
        if (b >= j->n_blocks) break;
        block_outputs(j, b);
    }
#else
    (void)is_main;
    for (b = 0; b < j->n_blocks; b++) block_first(j, b);
    for (b = 0; b < j->n_blocks; b++) in_order(self, j, b, q, P, unsolved);
    for (b = 0; b < j->n_blocks; b++) block_outputs(j, b);
#endif
}

#if OSP_THREADS
/* A thread of the batch, started once for all its rounds (not twice a round): it waits for
 * the next round (j->round moves on) or the end (j->quit), works on it, says it is done. */
static void *worker(void *arg)
{
    batch_job *j = (batch_job *)arg;
    unsigned long seen = 0;
    for (;;) {
        pthread_mutex_lock(&j->lock);
        while (j->round == seen && !j->quit) pthread_cond_wait(&j->cond, &j->lock);
        if (j->quit) {
            pthread_mutex_unlock(&j->lock);
            break;
        }
        seen = j->round;
        pthread_mutex_unlock(&j->lock);
        round_work(j->self, j, 0, NULL, NULL, NULL);
        pthread_mutex_lock(&j->lock);
        j->idle++;
        pthread_cond_broadcast(&j->cond);
        pthread_mutex_unlock(&j->lock);
    }
    return NULL;
}
#endif

/* The in-order pass over block b: the speculation checked (a block after one that ends with a
 * sensor excluded, or whose coning history differs from the recomputed one, runs again from
 * the true state), then the chain over its rows. */
static void in_order(EstimatorObject *self, batch_job *j, size_t b, double q[4], double P[9], size_t *unsolved)
{
    const int with_cov = self->est.with_cov;
    if (b > 0 && ((j->mons != NULL && !osp_block_clean(&j->mons[b - 1])) ||
                  !osp_block_same_history(&j->ests[b - 1], &j->specs[b])))
        block_local(j, b, j->mons != NULL ? &j->mons[b - 1] : NULL, &j->ests[b - 1]); /* again, in order */
    j->gap[b] = self->est.n_unsolved + *unsolved > 0;
    osp_block_chain(j->n_out[b], q, with_cov ? P : NULL, j->quat + 4 * j->out0[b],
                    with_cov ? j->cov + 9 * j->out0[b] : NULL);
    *unsolved += j->unsolved[b];
}

/* The block layout of a batch of n rows (j->n, K, n_sub0 set); 0 if it has fewer than two blocks. */
static int plan_blocks(EstimatorObject *self, batch_job *j)
{
    const size_t K = j->K;
    const uint64_t ns = self->est.n_samples;
    /* Position of row 0 counted from the estimator's start (from the pending interval's start
     * if the sample count and the interval disagree, e.g. after set_motion mid-stream). */
    const uint64_t pos0 = (ns - j->n_sub0) % K == 0 ? ns : j->n_sub0;
    const size_t W = self->mon != NULL ? (size_t)self->mon->cfg.window : 0;
    j->B = (block_rows + K - 1) / K * K;
    j->lead = W > OSP_CONING_ORDER ? W : OSP_CONING_ORDER;
    j->first = (size_t)((j->B - pos0 % j->B) % j->B);
    while (j->first < j->lead || j->first == 0) j->first += j->B;
    if (j->first >= j->n) return 0;
    j->n_blocks_all = 1 + (j->n - j->first + j->B - 1) / j->B;
    return j->n_blocks_all >= 2;
}

/* The batch in rounds of blocks: (1) the blocks' own passes in parallel, (2) in order: the
 * speculation checked (a block after one that ends with a sensor excluded, or whose coning
 * history differs from the recomputed one, runs again from the true state) and the chain
 * over the rows, (3) the rows' outputs (Euler angles, 1-sigma) in parallel, each step of a
 * block as soon as the one before it is done (round_work), on threads started once for the
 * batch: no thread waits at the end of a phase (~half a block, 1 ms, a round) and none is
 * started twice a round. Leaves the estimator and monitor as the sequential loop would.
 * Returns the number of unsolved output rows, or (size_t)-1 if out of memory. */
static size_t run_blocked(EstimatorObject *self, batch_job *j, int threads)
{
    const int with_cov = self->est.with_cov;
    double q[4], P[9];
    size_t unsolved = 0;
    int k;
    osp_monitor *carry = NULL; /* the true monitor at the next round's start */
    osp_estimator *carry_est;  /* the true estimator's history and pending interval there */
    j->ests = (osp_estimator *)malloc((2 * ROUND_BLOCKS + 1) * sizeof(osp_estimator));
    if (j->ests == NULL) return (size_t)-1;
    j->specs = j->ests + ROUND_BLOCKS;
    carry_est = j->ests + 2 * ROUND_BLOCKS;
    memcpy(carry_est, &self->est, sizeof *carry_est);
    if (self->mon != NULL) {
        /* Not zeroed (8 MB): each block's monitor empties its pattern cache at its first
         * copy and keeps it from round to round (osp_block_copy_monitor); only the pages
         * in use are touched. */
        j->mons = (osp_monitor *)malloc(ROUND_BLOCKS * sizeof(osp_monitor));
        carry = (osp_monitor *)malloc(sizeof(osp_monitor));
        memset(j->mon_fresh, 1, sizeof j->mon_fresh);
        if (j->mons == NULL || carry == NULL) {
            free(j->mons);
            free(carry);
            free(j->ests);
            return (size_t)-1;
        }
        osp_block_copy_monitor(carry, self->mon, 1);
    }
#if OSP_THREADS
    pthread_t tid[64];
    int started = 0;
    pthread_mutex_init(&j->lock, NULL);
    pthread_cond_init(&j->cond, NULL);
    if (threads > 64) threads = 64;
    if ((size_t)threads > j->n_blocks_all) threads = (int)j->n_blocks_all;
    for (k = 1; k < threads; k++)
        if (pthread_create(&tid[started], NULL, worker, j) == 0) started++; /* fewer threads if refused */
#else
    (void)threads;
#endif
    memcpy(q, self->est.quat, sizeof q);
    memcpy(P, self->est.cov_c_rad2, sizeof P);
    for (j->first_block = 0; j->first_block < j->n_blocks_all; j->first_block += j->n_blocks) {
        const size_t left = j->n_blocks_all - j->first_block;
        j->n_blocks = left < round_blocks ? left : round_blocks;
        j->start_mon = carry;
        j->start_est = carry_est;
        j->next = j->next3 = j->chained = 0;
        memset(j->done1, 0, sizeof j->done1);
        memset(j->unresolved, 0, sizeof j->unresolved); /* (a block without output rows counts none) */
#if OSP_THREADS
        pthread_mutex_lock(&j->lock);
        j->idle = 0;
        j->round++; /* the workers start on it */
        pthread_cond_broadcast(&j->cond);
        pthread_mutex_unlock(&j->lock);
#endif
        round_work(self, j, 1, q, P, &unsolved);
#if OSP_THREADS
        /* Every worker done with the round before the next reuses its blocks' state. */
        pthread_mutex_lock(&j->lock);
        while (j->idle < started) pthread_cond_wait(&j->cond, &j->lock);
        pthread_mutex_unlock(&j->lock);
#endif
        for (k = 0; k < (int)j->n_blocks; k++) j->unresolved_all += j->unresolved[k];
        if (carry != NULL) osp_block_copy_monitor(carry, &j->mons[j->n_blocks - 1], 0);
        memcpy(carry_est, &j->ests[j->n_blocks - 1], sizeof *carry_est);
    }
#if OSP_THREADS
    pthread_mutex_lock(&j->lock);
    j->quit = 1;
    pthread_cond_broadcast(&j->cond);
    pthread_mutex_unlock(&j->lock);
    for (k = 0; k < started; k++) pthread_join(tid[k], NULL);
    pthread_cond_destroy(&j->cond);
    pthread_mutex_destroy(&j->lock);
#endif
    /* The state after the last row, as the sequential loop leaves it. */
    memcpy(self->est.quat, q, sizeof q);
    if (with_cov)
        for (k = 0; k < 9; k++) self->est.cov_c_rad2[k / 3][k % 3] = P[k];
    self->est.n_samples += j->n;
    self->est.n_unsolved += unsolved;
    /* The coning history, the pending interval and the rounding cross term's memory of the
     * last row (its pattern and gain). */
    osp_block_take_history(&self->est, carry_est);
    if (carry != NULL) {
        osp_block_copy_monitor(self->mon, carry, 0); /* self->mon keeps its own pattern cache */
        free(carry);
        free(j->mons);
    }
    free(j->ests);
    return unsolved;
}

/* The last output row's outputs into the properties (self->out, self->dec). */
static void last_row_properties(EstimatorObject *self, const batch_job *j, size_t n_out)
{
    const size_t last = n_out - 1;
    osp_sample *o = &self->out;
    const unsigned f = (unsigned)j->flags[last];
    memset(o, 0, sizeof *o);
    osp_attitude_outputs(self->est.quat, (const double(*)[3])self->est.cov_c_rad2, (f & OSP_FLAG_UNSOLVED) != 0, 1,
                         o->quat, o->euler_deg, self->est.with_cov ? (double *)o->cov_c_rad2 : NULL,
                         self->est.with_cov ? o->sigma_euler_deg : NULL);
    memcpy(o->phi_rad, j->phi + 3 * last, sizeof o->phi_rad);
    o->n_used = (int)j->n_used[last];
    o->flags = f;
    if (self->mon != NULL) {
        self->dec.chi2 = j->chi2[last];
        self->dec.dof = (int)j->dofs[last];
        self->dec.excluded = (uint32_t)j->excl[last];
        self->dec.flags = f & (OSP_FLAG_ALARM | OSP_FLAG_UNRESOLVED | OSP_FLAG_UNMONITORED | OSP_FLAG_SLOW);
    }
}

static PyObject *Estimator_run(EstimatorObject *self, PyObject *args)
{
    enum { NB = 13 };
    PyObject *o[NB];
    Py_buffer v[NB];
    int have[NB] = {0}, k, ok = 1;
    /* 0 counts, 1-5 float outputs, 6-7 int outputs, 8 squal (input), 9 chi2 (float),
     * 10-11 chi2_dof, excluded (int): the last four only with monitoring; 12 restart (n bytes). */
    const char *names[NB] = {"counts", "quat", "euler_deg", "phi_rad", "cov_c", "sigma_euler_deg", "n_used", "flags",
                             "squal", "chi2", "chi2_dof", "excluded", "restart"};
    const Py_ssize_t per[NB] = {0, 4, 3, 3, 9, 3, 1, 1, 0, 1, 1, 1, 0};
    Py_ssize_t n, n_out, stride;
    size_t unsolved = 0, unresolved = 0;
    double *out[6] = {NULL, NULL, NULL, NULL, NULL, NULL};
    int64_t *ints[2] = {NULL, NULL};
    const double *squal = NULL;
    const unsigned char *restart = NULL;
    double *chi2 = NULL;
    int64_t *dofs = NULL, *excl = NULL;
    batch_job *j = NULL;

    if (check_ready(self) < 0) return NULL;
    for (k = 8; k < NB; k++) o[k] = Py_None;
    if (!PyArg_ParseTuple(args, "OOOOOOOO|OOOOO:_run", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7], &o[8],
                          &o[9], &o[10], &o[11], &o[12]))
        return NULL;
    stride = 2 * (Py_ssize_t)self->layout.n_sensors;
    if (PyObject_GetBuffer(o[0], &v[0], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    have[0] = 1;
    if (!is_f64(&v[0]) || v[0].len % (stride * 8) != 0) {
        PyErr_Format(PyExc_ValueError, "counts must be contiguous float64 of shape (n, %zd, 2)", stride / 2);
        ok = 0;
    }
    n = v[0].len / (stride * 8);
    /* Decimating: one output row per completed output interval. */
    n_out = ((Py_ssize_t)self->est.n_sub + n) / self->est.decimate;
    for (k = 1; ok && k < 8; k++) {
        if (o[k] == Py_None) continue;
        if ((k == 4 || k == 5) && !self->est.with_cov) continue; /* not computed */
        if (k < 6 ? get_f64(o[k], &v[k], n_out * per[k], 1, names[k]) : get_i64(o[k], &v[k], n_out, names[k])) {
            ok = 0;
            break;
        }
        have[k] = 1;
        if (k < 6)
            out[k - 1] = (double *)v[k].buf;
        else
            ints[k - 6] = (int64_t *)v[k].buf;
    }
    for (k = 8; ok && k < 12; k++) {
        if (o[k] == Py_None || self->mon == NULL) continue;
        if (k == 8 ? get_f64(o[k], &v[k], n * self->layout.n_sensors, 0, names[k])
                   : (k == 9 ? get_f64(o[k], &v[k], n_out, 1, names[k]) : get_i64(o[k], &v[k], n_out, names[k]))) {
            ok = 0;
            break;
        }
        have[k] = 1;
    }
    if (ok && o[12] != Py_None) {
        /* restart: n bytes (a bool array), nonzero: forget the coning history before that row. */
        if (PyObject_GetBuffer(o[12], &v[12], PyBUF_C_CONTIGUOUS) < 0) {
            ok = 0;
        } else {
            have[12] = 1;
            if (v[12].itemsize != 1 || v[12].len != n) {
                PyErr_Format(PyExc_ValueError, "restart must be %zd contiguous bool values", n);
                ok = 0;
            } else {
                restart = (const unsigned char *)v[12].buf;
            }
        }
    }
    if (have[8]) squal = (const double *)v[8].buf;
    if (have[9]) chi2 = (double *)v[9].buf;
    if (have[10]) dofs = (int64_t *)v[10].buf;
    if (have[11]) excl = (int64_t *)v[11].buf;
    /* Both cores: blocks of rows in parallel (csrc/osp_batch.h), under either motion model and
     * with decimation (blocks start at output interval boundaries, their coning history
     * recomputed from the rows before them). The calibration's share of the covariance (its
     * own chain F, added to every row's) is not split into blocks: those layouts run the
     * sequential loop when the covariance is wanted. */
    if (ok && n > 0 && self->threads > 1 && n_out > 0 && out[0] && out[2] && ints[0] && ints[1] &&
        (!self->est.with_cov ||
         (out[3] && out[4] && !self->layout.any_cal)) &&
        (self->mon == NULL || (chi2 && dofs && excl && (size_t)self->mon->cfg.window <= block_rows))) {
        j = (batch_job *)calloc(1, sizeof(batch_job));
        if (j == NULL) ok = 0;
        if (j != NULL) {
            j->self = self;
            j->n = (size_t)n;
            j->K = (size_t)self->est.decimate;
            j->n_sub0 = (size_t)self->est.n_sub;
            if (!plan_blocks(self, j)) {
                free(j);
                j = NULL;
            }
        }
        if (!ok) {
            for (k = 0; k < NB; k++)
                if (have[k]) PyBuffer_Release(&v[k]);
            return PyErr_NoMemory();
        }
    }
    if (j != NULL) {
        size_t st, j_unresolved;
        j->counts = (const double *)v[0].buf;
        j->squal = squal;
        j->restart = restart;
        j->quat = out[0], j->euler = out[1], j->phi = out[2], j->cov = out[3], j->sigma = out[4];
        j->n_used = ints[0], j->flags = ints[1], j->chi2 = chi2, j->dofs = dofs, j->excl = excl;
        self->busy = 1;
        Py_BEGIN_ALLOW_THREADS
        st = run_blocked(self, j, self->threads);
        if (st != (size_t)-1) last_row_properties(self, j, (size_t)n_out);
        Py_END_ALLOW_THREADS
        self->busy = 0;
        j_unresolved = j->unresolved_all;
        free(j);
        if (st == (size_t)-1) {
            for (k = 0; k < NB; k++)
                if (have[k]) PyBuffer_Release(&v[k]);
            return PyErr_NoMemory();
        }
        unsolved = st;
        unresolved = j_unresolved;
    } else if (ok && n > 0 && self->est.decimate > 1) {
        /* Row by row through the streaming call, which folds the samples; the properties
         * then describe the last output. */
        const double *counts = (const double *)v[0].buf;
        const Py_ssize_t ns = self->layout.n_sensors;
        Py_ssize_t r, w = 0;
        osp_sample so;
        osp_decision sd;
        self->busy = 1;
        Py_BEGIN_ALLOW_THREADS
        for (r = 0; r < n; r++) {
            unsigned f;
            if (restart != NULL && restart[r]) osp_estimator_restart_coning(&self->est);
            if (self->mon != NULL)
                f = osp_update_monitored(&self->est, self->mon, counts + r * stride, squal ? squal + r * ns : NULL, &so,
                                         &sd);
            else
                f = osp_update(&self->est, counts + r * stride, &so);
            if (f & OSP_FLAG_PENDING) continue;
            self->out = so;
            if (self->mon != NULL) self->dec = sd;
            if (out[0]) memcpy(out[0] + 4 * w, so.quat, sizeof so.quat);
            if (out[1]) memcpy(out[1] + 3 * w, so.euler_deg, sizeof so.euler_deg);
            if (out[2]) memcpy(out[2] + 3 * w, so.phi_rad, sizeof so.phi_rad);
            if (out[3]) memcpy(out[3] + 9 * w, so.cov_c_rad2, sizeof so.cov_c_rad2);
            if (out[4]) memcpy(out[4] + 3 * w, so.sigma_euler_deg, sizeof so.sigma_euler_deg);
            if (ints[0]) ints[0][w] = so.n_used;
            if (ints[1]) ints[1][w] = (int64_t)f;
            if (chi2) chi2[w] = sd.chi2;
            if (dofs) dofs[w] = sd.dof;
            if (excl) excl[w] = (int64_t)sd.excluded;
            unsolved += (f & OSP_FLAG_UNSOLVED) != 0;
            unresolved += (f & OSP_FLAG_UNRESOLVED) != 0;
            w++;
        }
        Py_END_ALLOW_THREADS
        self->busy = 0;
    } else if (ok && n > 0) {
        const double *counts = (const double *)v[0].buf;
        const Py_ssize_t last = n - 1;
        self->busy = 1;
        Py_BEGIN_ALLOW_THREADS
        /* All rows but the last by osp_run, the last by osp_update so that the properties
         * describe it; both run the same per-sample code (identical results). The coning
         * history restarts before the rows `restart` marks: the loop in segments between them. */
        Py_ssize_t a = 0, b;
        const Py_ssize_t ns = self->layout.n_sensors;
        while (a < last) {
            if (restart != NULL && restart[a]) osp_estimator_restart_coning(&self->est);
            for (b = a + 1; b < last && !(restart != NULL && restart[b]); b++) {}
            if (self->mon != NULL)
                unsolved += osp_run_monitored(&self->est, self->mon, (size_t)(b - a), counts + a * stride,
                                              squal ? squal + a * ns : NULL, out[0] ? out[0] + 4 * a : NULL,
                                              out[1] ? out[1] + 3 * a : NULL, out[2] ? out[2] + 3 * a : NULL,
                                              out[3] ? out[3] + 9 * a : NULL, out[4] ? out[4] + 3 * a : NULL,
                                              ints[0] ? ints[0] + a : NULL, ints[1] ? ints[1] + a : NULL,
                                              chi2 ? chi2 + a : NULL, dofs ? dofs + a : NULL, excl ? excl + a : NULL);
            else
                unsolved += osp_run(&self->est, (size_t)(b - a), counts + a * stride, out[0] ? out[0] + 4 * a : NULL,
                                    out[1] ? out[1] + 3 * a : NULL, out[2] ? out[2] + 3 * a : NULL,
                                    out[3] ? out[3] + 9 * a : NULL, out[4] ? out[4] + 3 * a : NULL,
                                    ints[0] ? ints[0] + a : NULL, ints[1] ? ints[1] + a : NULL);
            a = b;
        }
        if (restart != NULL && restart[last]) osp_estimator_restart_coning(&self->est);
        if (self->mon != NULL)
            osp_update_monitored(&self->est, self->mon, counts + last * stride, squal ? squal + last * ns : NULL,
                                 &self->out, &self->dec);
        else
            osp_update(&self->est, counts + last * stride, &self->out);
        Py_END_ALLOW_THREADS
        self->busy = 0;
        unsolved += (self->out.flags & OSP_FLAG_UNSOLVED) != 0;
        if (out[0]) memcpy(out[0] + 4 * last, self->out.quat, sizeof self->out.quat);
        if (out[1]) memcpy(out[1] + 3 * last, self->out.euler_deg, sizeof self->out.euler_deg);
        if (out[2]) memcpy(out[2] + 3 * last, self->out.phi_rad, sizeof self->out.phi_rad);
        if (out[3]) memcpy(out[3] + 9 * last, self->out.cov_c_rad2, sizeof self->out.cov_c_rad2);
        if (out[4]) memcpy(out[4] + 3 * last, self->out.sigma_euler_deg, sizeof self->out.sigma_euler_deg);
        if (ints[0]) ints[0][last] = self->out.n_used;
        if (ints[1]) ints[1][last] = (int64_t)self->out.flags;
        if (chi2) chi2[last] = self->dec.chi2;
        if (dofs) dofs[last] = self->dec.dof;
        if (excl) excl[last] = (int64_t)self->dec.excluded;
        if (self->mon != NULL) {
            if (ints[1] != NULL) {
                Py_ssize_t r;
                for (r = 0; r < n; r++) unresolved += (ints[1][r] & OSP_FLAG_UNRESOLVED) != 0;
            } else {
                unresolved = (size_t)-1; /* not known without the flags */
            }
        }
    }
    for (k = 0; k < NB; k++)
        if (have[k]) PyBuffer_Release(&v[k]);
    if (!ok) return NULL;
    if (unresolved == (size_t)-1) return Py_BuildValue("(nO)", (Py_ssize_t)unsolved, Py_None);
    return Py_BuildValue("(nn)", (Py_ssize_t)unsolved, (Py_ssize_t)unresolved);
}

static PyObject *Estimator_reset(EstimatorObject *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"quat", "cov_c", NULL};
    PyObject *qo = Py_None, *co = Py_None;
    Py_buffer qv, cv;
    double q[4] = {1.0, 0.0, 0.0, 0.0}, c[3][3];
    int have_c = 0;
    if (check_ready(self) < 0) return NULL;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "|OO:reset", kwlist, &qo, &co)) return NULL;
    if (qo != Py_None) {
        if (get_f64(qo, &qv, 4, 0, "quat") < 0) return NULL;
        memcpy(q, qv.buf, sizeof q);
        PyBuffer_Release(&qv);
    }
    if (co != Py_None) {
        if (get_f64(co, &cv, 9, 0, "cov_c") < 0) return NULL;
        memcpy(c, cv.buf, sizeof c);
        PyBuffer_Release(&cv);
        have_c = 1;
    }
    if (osp_estimator_reset(&self->est, q, have_c ? (const double(*)[3])c : NULL) != OSP_OK) {
        PyErr_SetString(PyExc_ValueError, "reset: quat must be finite and non-zero, cov_c finite, symmetric "
                                          "and positive semi-definite");
        return NULL;
    }
    if (self->mon != NULL) osp_monitor_reset(self->mon);
    memset(&self->dec, 0, sizeof self->dec);
    memset(&self->out, 0, sizeof self->out);
    memcpy(self->out.quat, self->est.quat, sizeof q);
    if (self->out.quat[0] < 0)
        for (int j = 0; j < 4; j++) self->out.quat[j] = -self->out.quat[j];
    Py_RETURN_NONE;
}

/* _set_monitor(thresholds, fault2, ok2, hold_off, readmit_after, max_excluded, window, min_squal[, mismatch_rows])
 * thresholds: chi2.isf(p_false_alarm, d) for d = 1 .. 2N - 3. Returns (can_isolate,
 * undetectable mask, exclusion). Restarts monitoring (nothing excluded, empty window). */
static PyObject *Estimator_set_monitor(EstimatorObject *self, PyObject *args)
{
    PyObject *to;
    Py_buffer tv;
    osp_monitor_config cfg;
    double fault2, ok2, min_squal;
    int hold_off, readmit_after, max_excluded, window, mismatch_rows = 50, d, st;
    const int N = self->layout.n_sensors;
    if (check_ready(self) < 0) return NULL;
    if (!PyArg_ParseTuple(args, "Oddiiiid|i:_set_monitor", &to, &fault2, &ok2, &hold_off, &readmit_after,
                          &max_excluded, &window, &min_squal, &mismatch_rows))
        return NULL;
    if (get_f64(to, &tv, 2 * N - 3, 0, "thresholds") < 0) return NULL;
    memset(&cfg, 0, sizeof cfg);
    cfg.chi2_threshold[0] = Py_HUGE_VAL;
    for (d = 1; d <= 2 * N - 3; d++) cfg.chi2_threshold[d] = ((const double *)tv.buf)[d - 1];
    PyBuffer_Release(&tv);
    cfg.fault_threshold_2dof = fault2;
    cfg.consistent_threshold_2dof = ok2;
    cfg.hold_off = hold_off;
    cfg.readmit_after = readmit_after;
    cfg.max_excluded = max_excluded;
    cfg.window = window;
    cfg.min_squal = min_squal;
    cfg.mismatch_rows = mismatch_rows;
    if (self->mon == NULL) {
        self->mon = (osp_monitor *)PyMem_Calloc(1, sizeof(osp_monitor));
        if (self->mon == NULL) return PyErr_NoMemory();
    }
    st = osp_monitor_init(self->mon, &self->layout, &cfg);
    if (st != OSP_OK) {
        PyMem_Free(self->mon);
        self->mon = NULL;
        PyErr_Format(PyExc_ValueError,
                     "invalid monitor settings (window must be 0 .. %d, counts >= 0, thresholds > 0)",
                     OSP_MONITOR_MAX_WINDOW);
        return NULL;
    }
    memset(&self->dec, 0, sizeof self->dec);
    return Py_BuildValue("(iki)", self->mon->can_isolate, (unsigned long)self->mon->undetectable,
                         self->mon->exclusion);
}

/* _set_motion(motion, decimate): osp_estimator_set_motion (0 fixed axis, 1 continuous). */
static PyObject *Estimator_set_motion(EstimatorObject *self, PyObject *args)
{
    int motion, decimate;
    if (check_ready(self) < 0) return NULL;
    if (!PyArg_ParseTuple(args, "ii:_set_motion", &motion, &decimate)) return NULL;
    if (osp_estimator_set_motion(&self->est, motion, decimate) != OSP_OK) {
        PyErr_SetString(PyExc_ValueError, "motion must be 0 (fixed axis) or 1 (continuous) and decimate >= 1");
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyObject *Estimator_restart_coning(EstimatorObject *self, PyObject *unused)
{
    (void)unused;
    if (check_ready(self) < 0) return NULL;
    osp_estimator_restart_coning(&self->est);
    Py_RETURN_NONE;
}

/* _times(t, gap): the times of the next samples for the time-gap rule (osp_estimator_time);
 * gap (int64, n) is set to 1 where a sample ends a jump in t. All times are checked before
 * any is registered, so a bad one changes nothing. */
static PyObject *Estimator_times(EstimatorObject *self, PyObject *args)
{
    PyObject *to, *go;
    Py_buffer tv, gv;
    Py_ssize_t n, r;
    const double *t;
    int64_t *gap;
    if (check_ready(self) < 0) return NULL;
    if (!PyArg_ParseTuple(args, "OO", &to, &go)) return NULL;
    if (PyObject_GetBuffer(to, &tv, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (!is_f64(&tv)) {
        PyBuffer_Release(&tv);
        PyErr_SetString(PyExc_ValueError, "t must be contiguous float64 values");
        return NULL;
    }
    n = tv.len / 8;
    if (get_i64(go, &gv, n, "gap") < 0) {
        PyBuffer_Release(&tv);
        return NULL;
    }
    t = (const double *)tv.buf;
    gap = (int64_t *)gv.buf;
    for (r = 0; r < n; r++) {
        const int cap = OSP_GAP_WINDOW + 1;
        const double prev = r > 0 ? t[r - 1]
                            : (self->est.n_recent > 0 ? self->est.t_recent[(self->est.t_next + cap - 1) % cap] : -INFINITY);
        if (!isfinite(t[r]) || !(t[r] > prev)) {
            PyBuffer_Release(&tv);
            PyBuffer_Release(&gv);
            PyErr_Format(PyExc_ValueError, "t[%zd] = %g is not finite or not after the time before it", r, t[r]);
            return NULL;
        }
    }
    for (r = 0; r < n; r++) gap[r] = osp_estimator_time(&self->est, t[r]) == 1;
    PyBuffer_Release(&tv);
    PyBuffer_Release(&gv);
    Py_RETURN_NONE;
}

static PyObject *get_gap_sample(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromUnsignedLongLong(self->est.gap_sample);
}

static PyObject *get_gap_factor(EstimatorObject *self, void *c)
{
    (void)c;
    return PyFloat_FromDouble(self->est.gap_factor);
}

static int set_gap_factor(EstimatorObject *self, PyObject *value, void *c)
{
    double f;
    (void)c;
    if (value == NULL) {
        PyErr_SetString(PyExc_AttributeError, "gap_factor cannot be deleted");
        return -1;
    }
    f = PyFloat_AsDouble(value);
    if (f == -1.0 && PyErr_Occurred()) return -1;
    self->est.gap_factor = f;
    return 0;
}

static PyObject *get_motion_code(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->est.motion);
}
static PyObject *get_decimate(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->est.decimate);
}
static PyObject *get_pending(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->est.n_sub);
}

static PyObject *tuple_of(const double *v, int n)
{
    PyObject *t = PyTuple_New(n);
    int i;
    if (t == NULL) return NULL;
    for (i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (f == NULL || PyTuple_SetItem(t, i, f) < 0) {
            Py_DECREF(t);
            return NULL;
        }
    }
    return t;
}

static PyObject *get_quat(EstimatorObject *self, void *c)
{
    (void)c;
    return tuple_of(self->out.quat, 4);
}
static PyObject *get_euler(EstimatorObject *self, void *c)
{
    (void)c;
    return tuple_of(self->out.euler_deg, 3);
}
static PyObject *get_phi(EstimatorObject *self, void *c)
{
    (void)c;
    return tuple_of(self->out.phi_rad, 3);
}
static PyObject *get_cov(EstimatorObject *self, void *c)
{
    (void)c;
    if (!self->est.with_cov) Py_RETURN_NONE;
    /* With a calibration covariance the reported covariance (the last sample's) has its
     * share too; the state holds the noise's only. */
    if (self->layout.any_cal && self->est.n_samples > 0) return tuple_of(&self->out.cov_c_rad2[0][0], 9);
    return tuple_of(&self->est.cov_c_rad2[0][0], 9);
}
static PyObject *get_sigma(EstimatorObject *self, void *c)
{
    (void)c;
    if (!self->est.with_cov) Py_RETURN_NONE;
    return tuple_of(self->out.sigma_euler_deg, 3);
}
static PyObject *get_flags(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromUnsignedLong(self->out.flags);
}
static PyObject *get_n_used(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->out.n_used);
}
static PyObject *get_n_samples(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromUnsignedLongLong(self->est.n_samples);
}
static PyObject *get_n_sensors(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->layout.n_sensors);
}
static PyObject *get_chi2(EstimatorObject *self, void *c)
{
    (void)c;
    if (self->mon == NULL) Py_RETURN_NONE;
    return PyFloat_FromDouble(self->dec.chi2);
}
static PyObject *get_chi2_dof(EstimatorObject *self, void *c)
{
    (void)c;
    if (self->mon == NULL) Py_RETURN_NONE;
    return PyLong_FromLong(self->dec.dof);
}
static PyObject *get_excluded(EstimatorObject *self, void *c)
{
    (void)c;
    if (self->mon == NULL) Py_RETURN_NONE;
    return PyLong_FromUnsignedLong(self->dec.excluded);
}
static PyObject *get_monitoring(EstimatorObject *self, void *c)
{
    (void)c;
    return PyBool_FromLong(self->mon != NULL);
}
static PyObject *get_uncertainty(EstimatorObject *self, void *c)
{
    (void)c;
    return PyBool_FromLong(self->est.with_cov);
}

static PyObject *get_threads(EstimatorObject *self, void *c)
{
    (void)c;
    return PyLong_FromLong(self->threads);
}
static int set_threads(EstimatorObject *self, PyObject *value, void *c)
{
    long t;
    (void)c;
    if (value == NULL) {
        PyErr_SetString(PyExc_AttributeError, "threads cannot be deleted");
        return -1;
    }
    t = PyLong_AsLong(value);
    if (t == -1 && PyErr_Occurred()) return -1;
    if (t < 1 || t > 64) {
        PyErr_Format(PyExc_ValueError, "threads must be 1 .. 64, got %ld", t);
        return -1;
    }
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "Estimator is in use by another thread");
        return -1;
    }
    self->threads = OSP_THREADS ? (int)t : 1;
    return 0;
}

static PyGetSetDef Estimator_getset[] = {
    {"threads", (getter)get_threads, (setter)set_threads,
     "Threads of batch(): 1 the sequential loop; more: blocks of rows in parallel (the same result "
     "bit for bit).", NULL},
    {"quat", (getter)get_quat, NULL, "Attitude after the last sample, (w, x, y, z), w >= 0; NaN if it was unsolved.", NULL},
    {"euler_deg", (getter)get_euler, NULL, "(psi_z, psi_y, psi_x) of the last sample, Z-Y-X, degrees.", NULL},
    {"phi_c", (getter)get_phi, NULL, "Increment of the last interval, rotation vector in C, rad (NaN if unsolved).", NULL},
    {"cov_c", (getter)get_cov, NULL,
     "Attitude error covariance in C, rad^2, 9 values row-major (None without uncertainty).", NULL},
    {"sigma_euler_deg", (getter)get_sigma, NULL, "1-sigma of euler_deg, degrees (None without uncertainty).", NULL},
    {"flags", (getter)get_flags, NULL, "Flags of the last sample (bit 0: unsolved).", NULL},
    {"n_used", (getter)get_n_used, NULL, "Sensors with a reading in the last sample.", NULL},
    {"n_samples", (getter)get_n_samples, NULL, "Samples processed since construction or reset().", NULL},
    {"gap_sample", (getter)get_gap_sample, NULL,
     "Sample number (1-based, since construction or reset()) of the first jump in t the time-gap rule found; 0: none.",
     NULL},
    {"gap_factor", (getter)get_gap_factor, (setter)set_gap_factor,
     "Time-gap rule: an interval beyond gap_factor times the median of the previous ones is a jump in t "
     "(default 5, OSP_GAP_FACTOR; <= 0: no rule).", NULL},
    {"n_sensors", (getter)get_n_sensors, NULL, "Sensors of the layout.", NULL},
    {"uncertainty", (getter)get_uncertainty, NULL, "True if the covariance is propagated.", NULL},
    {"chi2", (getter)get_chi2, NULL, "Residual statistic of the last sample's used sensors (None without monitoring).", NULL},
    {"chi2_dof", (getter)get_chi2_dof, NULL, "Its degrees of freedom, 2k - 3 (None without monitoring).", NULL},
    {"excluded", (getter)get_excluded, NULL,
     "Bit mask of the sensors the monitor excluded in the last sample (None without monitoring).", NULL},
    {"monitoring", (getter)get_monitoring, NULL, "True if the integrity monitor runs.", NULL},
    {"_motion_code", (getter)get_motion_code, NULL, "Motion model: 0 fixed axis, 1 continuous.", NULL},
    {"decimate", (getter)get_decimate, NULL, "Samples folded into one output interval.", NULL},
    {"pending", (getter)get_pending, NULL, "Samples folded into the output interval not yet complete.", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyMethodDef Estimator_methods[] = {
    {"update", (PyCFunction)(void (*)(void))Estimator_update, METH_FASTCALL,
     "update(counts_row, squal=None, /)\n--\n\n"
     "Process one sample and return the attitude.\n\n"
     "Parameters\n----------\n"
     "counts_row : array_like, shape (N, 2)\n"
     "    ``[dx, dy]`` counts of every sensor over the interval; NaN (or inf) where a\n"
     "    sensor gave no reading. A C-contiguous float64 array takes the fast path.\n\n"
     "Returns\n-------\n"
     "tuple of 4 float\n"
     "    Attitude ``(w, x, y, z)``, ``w >= 0`` (docs/conventions.md §1); all NaN if the sensors with a\n"
     "    reading cannot observe all three axes (then ``flags & 1``; the next sample\n"
     "    carries on as if the shell had not turned). Euler angles, flags and\n"
     "    uncertainty of the sample are in the properties. None while decimating, until the\n"
     "    sample that completes the output interval.\n"
     "squal : array_like, shape (N,), optional\n"
     "    Surface quality of the row, for the monitor's gate (NaN: not logged).\n"},
    {"_set_monitor", (PyCFunction)Estimator_set_monitor, METH_VARARGS,
     "_set_monitor(thresholds, fault2, ok2, hold_off, readmit_after, max_excluded, window, min_squal)\n--\n\n"
     "Turn on the C integrity monitor (use Estimator(layout, monitor=...)).\n"},
    {"_set_motion", (PyCFunction)Estimator_set_motion, METH_VARARGS,
     "_set_motion(motion, decimate)\n--\n\n"
     "Motion model (0 fixed axis, 1 continuous) and decimation (use Estimator(layout, motion_model=..., decimate=...)).\n"},
    {"_times", (PyCFunction)Estimator_times, METH_VARARGS,
     "_times(t, gap)\n--\n\n"
     "Low level: the times of the next samples for the time-gap rule; gap (int64) set to 1 at a jump in t.\n"},
    {"restart_coning", (PyCFunction)Estimator_restart_coning, METH_NOARGS,
     "restart_coning()\n--\n\n"
     "Forget the previous increments of the coning correction (call it at a time gap or dropped sample).\n"},
    {"_run", (PyCFunction)Estimator_run, METH_VARARGS,
     "_run(counts, quat, euler_deg, phi_c, cov_c, sigma_euler_deg, n_used, flags, squal=None, chi2=None, "
     "chi2_dof=None, excluded=None, restart=None)\n--\n\n"
     "Low level batch: fill preallocated C-contiguous outputs (or None to skip); returns the\n"
     "numbers of unsolved and of unresolved output rows (None if flags is None in the sequential loop). restart: n bools, the coning history restarts before those rows.\n"
     "Use Estimator.batch.\n"},
    {"reset", (PyCFunction)(void (*)(void))Estimator_reset, METH_VARARGS | METH_KEYWORDS,
     "reset(quat=None, cov_c=None)\n--\n\n"
     "Restart at attitude ``quat`` (w, x, y, z; identity if None) with covariance ``cov_c``\n"
     "(3, 3) rad^2 (zero if None), and restart the sample count.\n"},
    {NULL, NULL, 0, NULL},
};

static PyType_Slot Estimator_slots[] = {
    {Py_tp_doc, "Estimator(position_mm, x_axis, y_axis, counts_per_mm, noise_mm, misalignment_deg, scale, "
                "uncertainty=True, rounding=None, calibration_cov=None)\n--\n\n"
                "C estimator state (see optosphere.Estimator, which builds it from a Layout)."},
    {Py_tp_init, (void *)Estimator_init},
    {Py_tp_new, (void *)PyType_GenericNew},
    {Py_tp_dealloc, (void *)Estimator_dealloc},
    {Py_tp_methods, Estimator_methods},
    {Py_tp_getset, Estimator_getset},
    {0, NULL},
};

static PyType_Spec Estimator_spec = {
    "optosphere._core.Estimator",
    sizeof(EstimatorObject),
    0,
    Py_TPFLAGS_DEFAULT | Py_TPFLAGS_BASETYPE,
    Estimator_slots,
};

/* ------------------------------------------------------------------ RLS */

static PyObject *rls_run(PyObject *mod, PyObject *args)
{
    PyObject *o[6];
    Py_buffer v[6];
    int have[6] = {0, 0, 0, 0, 0, 0}, k, st = OSP_OK, ok = 1;
    Py_ssize_t p, n;
    double lam;
    size_t failed = 0;
    (void)mod;
    if (!PyArg_ParseTuple(args, "OOOOOdO:rls_run", &o[0], &o[1], &o[2], &o[3], &o[4], &lam, &o[5])) return NULL;
    /* x (p,) writable, P (p, p) writable, A (n, 2, p), y (n, 2), w (n,), hist (n, p) or None */
    if (PyObject_GetBuffer(o[0], &v[0], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) return NULL;
    have[0] = 1;
    p = v[0].len / 8;
    if (!is_f64(&v[0]) || p < 1 || p > OSP_RLS_MAX_PARAMS) {
        PyErr_Format(PyExc_ValueError, "x must be 1 to %d contiguous float64 values", OSP_RLS_MAX_PARAMS);
        ok = 0;
    }
    if (ok && PyObject_GetBuffer(o[4], &v[4], PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
        have[4] = 1;
        n = v[4].len / 8;
        if (!is_f64(&v[4])) {
            PyErr_SetString(PyExc_ValueError, "w must be contiguous float64");
            ok = 0;
        }
    } else {
        ok = 0;
        n = 0;
    }
    if (ok && get_f64(o[1], &v[1], p * p, 1, "P") == 0) have[1] = 1; else ok = 0;
    if (ok && get_f64(o[2], &v[2], n * 2 * p, 0, "A") == 0) have[2] = 1; else ok = 0;
    if (ok && get_f64(o[3], &v[3], n * 2, 0, "y") == 0) have[3] = 1; else ok = 0;
    if (ok && o[5] != Py_None) {
        if (get_f64(o[5], &v[5], n * p, 1, "history") == 0) have[5] = 1; else ok = 0;
    }
    if (ok) {
        Py_BEGIN_ALLOW_THREADS
        st = osp_rls_run((int)p, (double *)v[0].buf, (double *)v[1].buf, (size_t)n, (const double *)v[2].buf,
                         (const double *)v[3].buf, (const double *)v[4].buf, lam,
                         have[5] ? (double *)v[5].buf : NULL, &failed);
        Py_END_ALLOW_THREADS
    }
    for (k = 0; k < 6; k++)
        if (have[k]) PyBuffer_Release(&v[k]);
    if (!ok) return NULL;
    if (st != OSP_OK) {
        if (st == OSP_ESINGULAR)
            PyErr_Format(PyExc_ValueError, "row %zu: A P A^T + lam/w I is not positive definite (is P?)", failed);
        else
            PyErr_Format(PyExc_ValueError,
                         "row %zu: invalid input (lam must be in (0, 1], w >= 0, A and y finite)", failed);
        return NULL;
    }
    Py_RETURN_NONE;
}

/* For the tests: small blocks exercise many blocks, speculations and rounds on small logs.
 * Not thread-safe against running batches (only tests call it). */
static PyObject *set_blocking(PyObject *mod, PyObject *args)
{
    Py_ssize_t rows, blocks;
    PyObject *old;
    (void)mod;
    if (!PyArg_ParseTuple(args, "nn:_set_blocking", &rows, &blocks)) return NULL;
    if (rows < 1 || blocks < 1 || blocks > ROUND_BLOCKS) {
        PyErr_Format(PyExc_ValueError, "block rows >= 1 and 1 .. %d blocks per round", ROUND_BLOCKS);
        return NULL;
    }
    old = Py_BuildValue("(nn)", (Py_ssize_t)block_rows, (Py_ssize_t)round_blocks);
    block_rows = (size_t)rows;
    round_blocks = (size_t)blocks;
    return old;
}

/* ------------------------------------------------------------------ times */

/* One pass over a whole log's times, in parallel, for what estimate() needs of them besides
 * the estimator: the coning restarts (coning.restarts), the track's times (every k-th from
 * e0) and whether a time gap (io.log.time_gaps) is possible at all. In Python these are
 * three passes over t (~6 ms for 2 M rows) on one core while the other waits. */
typedef struct {
    const double *t;
    size_t a, b, n;          /* rows [a, b) of n */
    double *t_out;           /* NULL: not asked */
    size_t e0, k;            /* output row o is row e0 + o k */
    unsigned char *restart;  /* written only where 1 (the caller's zeros elsewhere) */
    double tol, factor;
    size_t n_restart;
    int gap_possible;
} time_job;

#define TIME_SUB 2048 /* rows per sub-block: their times stay in L1 for the second look */

/* The exact coning.restarts rule at row r >= 2: |dt_r / dt_(r-1) - 1| > tol, numpy's
 * operations in its order (the ratio, minus 1, its magnitude; no product to contract). */
static int restart_rule(const double *t, size_t r, double tol)
{
    return fabs((t[r] - t[r - 1]) / (t[r - 1] - t[r - 2]) - 1.0) > tol;
}

/* The smallest and largest of the intervals t[i+1] - t[i], i in [i0, i1), and their sum (not
 * finite if any interval is not: the min and max comparisons skip a NaN). Four of each, so
 * that the comparisons' latency does not chain. */
static void interval_range(const double *t, size_t i0, size_t i1, double *lo, double *hi, double *sum)
{
    double m[4] = {HUGE_VAL, HUGE_VAL, HUGE_VAL, HUGE_VAL}, M[4] = {-HUGE_VAL, -HUGE_VAL, -HUGE_VAL, -HUGE_VAL};
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    size_t i, c;
    for (i = i0; i + 4 <= i1; i += 4)
        for (c = 0; c < 4; c++) {
            const double d = t[i + c + 1] - t[i + c];
            m[c] = d < m[c] ? d : m[c];
            M[c] = d > M[c] ? d : M[c];
            s[c] += d;
        }
    for (; i < i1; i++) {
        const double d = t[i + 1] - t[i];
        m[0] = d < m[0] ? d : m[0];
        M[0] = d > M[0] ? d : M[0];
        s[0] += d;
    }
    for (c = 1; c < 4; c++) {
        m[0] = m[c] < m[0] ? m[c] : m[0];
        M[0] = M[c] > M[0] ? M[c] : M[0];
        s[0] += s[c];
    }
    *lo = m[0], *hi = M[0], *sum = s[0];
}

static void time_chunk(time_job *j)
{
    const double *t = j->t;
    const size_t n = j->n, nd = n > 0 ? n - 1 : 0;
    /* A screen without division, far from the rule's edge: with m and M the smallest and
     * largest interval around a sub-block, M - m <= 0.99 tol m bounds |dt_r - dt_(r-1)| by
     * 0.99 tol dt_(r-1) for each of its rows: the rule's ratio is within 0.99 tol of 1, ~1e-3
     * tol from the threshold where rounding errors are ~1e-16, so no row of it restarts.
     * Otherwise its rows get the exact rule. */
    const double screen = 0.99 * j->tol;
    size_t a, o;
    if (j->t_out != NULL && j->b > j->e0) {
        o = j->a <= j->e0 ? 0 : (j->a - j->e0 + j->k - 1) / j->k;
        if (j->k == 1)
            memcpy(j->t_out + o, t + j->e0 + o, (j->b - j->e0 - o) * sizeof *t);
        else
            for (a = j->e0 + o * j->k; a < j->b; a += j->k, o++) j->t_out[o] = t[a];
    }
    if (nd == 0) return;
    for (a = j->a; a < j->b; a += TIME_SUB) {
        const size_t b = j->b - a > TIME_SUB ? a + TIME_SUB : j->b;
        /* The intervals from 16 before the sub-block to its end: the two before each row for
         * the restarts, the window before each interval for the gaps. */
        const size_t i0 = a < 16 ? 0 : a - 16, i1 = b < nd ? b : nd;
        double m, M, sum;
        int odd;
        size_t r;
        if (i1 <= i0) continue;
        interval_range(t, i0, i1, &m, &M, &sum);
        odd = !(m > 0.0) || !(sum - sum == 0.0); /* an interval not positive, or not finite */
        if (odd || !(M - m <= screen * m))
            for (r = a < 2 ? 2 : a; r < b; r++)
                if (restart_rule(t, r, j->tol)) {
                    j->restart[r] = 1;
                    j->n_restart++;
                }
        /* time_gaps (none with fewer than 5 intervals): interval i (>= 4) is a gap only if it
         * exceeds factor times the median of the up to 16 intervals before it, which is at
         * least their minimum, at least m: with M <= factor m no interval of the sub-block is
         * a gap. Not finite and positive: possible (the exact rule decides). */
        if (nd >= 5 && (odd || M > j->factor * m)) j->gap_possible = 1;
    }
}

#if OSP_THREADS
static void *time_worker(void *arg)
{
    time_chunk((time_job *)arg);
    return NULL;
}
#endif

static PyObject *time_scan(PyObject *mod, PyObject *args)
{
    PyObject *ot, *oo, *orst;
    Py_buffer vt, vo, vr;
    Py_ssize_t e0, k, n, n_out = 0;
    double tol, factor;
    int threads, c, have_o = 0;
    size_t n_restart = 0;
    int gap_possible = 0;
    time_job jobs[64];
    (void)mod;
    if (!PyArg_ParseTuple(args, "OOnnOddi:time_scan", &ot, &oo, &e0, &k, &orst, &tol, &factor, &threads)) return NULL;
    if (PyObject_GetBuffer(ot, &vt, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return NULL;
    if (!is_f64(&vt)) {
        PyBuffer_Release(&vt);
        PyErr_SetString(PyExc_ValueError, "t must be contiguous float64");
        return NULL;
    }
    n = vt.len / 8;
    if (k < 1 || e0 < 0) {
        PyBuffer_Release(&vt);
        PyErr_SetString(PyExc_ValueError, "time_scan: k must be >= 1 and e0 >= 0");
        return NULL;
    }
    if (oo != Py_None) {
        n_out = n > e0 ? (n - e0 + k - 1) / k : 0;
        if (get_f64(oo, &vo, n_out, 1, "t_out") < 0) {
            PyBuffer_Release(&vt);
            return NULL;
        }
        have_o = 1;
    }
    if (PyObject_GetBuffer(orst, &vr, PyBUF_C_CONTIGUOUS | PyBUF_WRITABLE) < 0 || vr.itemsize != 1 || vr.len != n) {
        if (!PyErr_Occurred()) {
            PyBuffer_Release(&vr);
            PyErr_Format(PyExc_ValueError, "restart must be %zd contiguous writable bool values", n);
        }
        PyBuffer_Release(&vt);
        if (have_o) PyBuffer_Release(&vo);
        return NULL;
    }
    if (threads < 1) threads = 1;
    if (threads > 64) threads = 64;
    if (n < 65536) threads = 1; /* a thread's start costs more than the pass of a short log */
    for (c = 0; c < threads; c++) {
        time_job *j = &jobs[c];
        memset(j, 0, sizeof *j);
        j->t = (const double *)vt.buf;
        j->n = (size_t)n;
        j->a = (size_t)n * (size_t)c / (size_t)threads;
        j->b = (size_t)n * (size_t)(c + 1) / (size_t)threads;
        j->t_out = have_o ? (double *)vo.buf : NULL;
        j->e0 = (size_t)e0;
        j->k = (size_t)k;
        j->restart = (unsigned char *)vr.buf;
        j->tol = tol;
        j->factor = factor;
    }
    Py_BEGIN_ALLOW_THREADS
    {
#if OSP_THREADS
        pthread_t tid[64];
        int started[64] = {0};
        for (c = 1; c < threads; c++) started[c] = pthread_create(&tid[c], NULL, time_worker, &jobs[c]) == 0;
        time_chunk(&jobs[0]);
        for (c = 1; c < threads; c++) {
            if (started[c])
                pthread_join(tid[c], NULL);
            else
                time_chunk(&jobs[c]); /* refused: this thread does it */
        }
#else
        for (c = 0; c < threads; c++) time_chunk(&jobs[c]);
#endif
    }
    Py_END_ALLOW_THREADS
    for (c = 0; c < threads; c++) {
        n_restart += jobs[c].n_restart;
        gap_possible |= jobs[c].gap_possible;
    }
    PyBuffer_Release(&vt);
    PyBuffer_Release(&vr);
    if (have_o) PyBuffer_Release(&vo);
    return Py_BuildValue("(nO)", (Py_ssize_t)n_restart, gap_possible ? Py_True : Py_False);
}

static PyObject *chi2_isf(PyObject *mod, PyObject *args)
{
    double p;
    int dof;
    (void)mod;
    if (!PyArg_ParseTuple(args, "di:chi2_isf", &p, &dof)) return NULL;
    return PyFloat_FromDouble(osp_chi2_isf(p, dof));
}

static PyMethodDef module_methods[] = {
    {"_set_blocking", set_blocking, METH_VARARGS,
     "_set_blocking(block_rows, round_blocks) -> old\n--\n\nRows per block and blocks per round of the threaded "
     "batch (default 8192, 32); for tests.\n"},
    {"time_scan", time_scan, METH_VARARGS,
     "time_scan(t, t_out, e0, k, restart, tol, factor, threads) -> (n_restart, gap_possible)\n--\n\n"
     "One parallel pass over a log's times t (n,): restart (n bools, zeros) gets 1 where the coning history\n"
     "restarts (coning.restarts with tolerance tol), t_out (or None) the times t[e0::k], and gap_possible\n"
     "is False only if io.log.time_gaps(t, factor=factor) has no gap. For estimate().\n"},
    {"chi2_isf", chi2_isf, METH_VARARGS,
     "chi2_isf(p, dof)\n--\n\nThe C core's chi-square upper quantile (osp_chi2_isf), for firmware thresholds.\n"},
    {"rls_run", rls_run, METH_VARARGS,
     "rls_run(x, P, A, y, w, lam, history)\n--\n\n"
     "In-place recursive least squares over n rows (see optosphere.core.rls_update_batch).\n"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module_def = {
    PyModuleDef_HEAD_INIT, "_core", "optosphere C99 core (csrc/optosphere.h), CPython binding.", -1, module_methods,
    NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__core(void)
{
    PyObject *m = PyModule_Create(&module_def), *tp;
    if (m == NULL) return NULL;
    tp = PyType_FromSpec(&Estimator_spec);
    if (tp == NULL || PyModule_AddObject(m, "Estimator", tp) < 0) {
        Py_XDECREF(tp);
        Py_DECREF(m);
        return NULL;
    }
    if (PyModule_AddIntConstant(m, "MAX_SENSORS", OSP_MAX_SENSORS) < 0 ||
        PyModule_AddIntConstant(m, "RLS_MAX_PARAMS", OSP_RLS_MAX_PARAMS) < 0 ||
        PyModule_AddIntConstant(m, "FLAG_UNSOLVED", OSP_FLAG_UNSOLVED) < 0 ||
        PyModule_AddIntConstant(m, "MONITOR_MAX_WINDOW", OSP_MONITOR_MAX_WINDOW) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
