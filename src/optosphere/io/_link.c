/*
 * optosphere.io._link: the link protocol's C encoder and decoder (csrc/osp_link.c, the very
 * code firmware links) for Python.  Stable ABI and the buffer protocol only (no NumPy C API);
 * the Python face is optosphere/io/link.py.
 *
 * Decoded frames come out as rows of uint32 in a caller's buffer, `width` values a row:
 *   data      [2, seq, t_us, n, dx_total, dy_total, squal, status, ... (n sensors)]
 *   header    [1, n, flags, rate_mhz, layout_id, boot_id, next_seq, version]
 *   version   [3, version]                 a whole frame of another protocol version
 *   too wide  [4, n, seq, t_us]            a data frame with more sensors than the row holds
 * Everything else the decoder drops is counted in its statistics.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#include "osp_link.h"

static int check_state(Py_buffer *st)
{
    if (st->len != (Py_ssize_t)sizeof(osp_link_decoder) || ((uintptr_t)st->buf % 8u) != 0) {
        PyErr_SetString(PyExc_ValueError, "decoder state: a writable, 8-byte aligned buffer of decoder_size() bytes");
        return -1;
    }
    return 0;
}

static PyObject *crc32c(PyObject *self, PyObject *args)
{
    Py_buffer b;
    unsigned long crc = 0;
    uint32_t r;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*|k", &b, &crc)) return NULL;
    r = osp_link_crc32c((uint32_t)crc, (const uint8_t *)b.buf, (size_t)b.len);
    PyBuffer_Release(&b);
    return PyLong_FromUnsignedLong(r);
}

static PyObject *decoder_size(PyObject *self, PyObject *args)
{
    (void)self;
    (void)args;
    return PyLong_FromSize_t(sizeof(osp_link_decoder));
}

static PyObject *decoder_init(PyObject *self, PyObject *args)
{
    Py_buffer st;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*", &st)) return NULL;
    if (check_state(&st) == 0) osp_link_decoder_init((osp_link_decoder *)st.buf);
    PyBuffer_Release(&st);
    if (PyErr_Occurred()) return NULL;
    Py_RETURN_NONE;
}

static PyObject *decoder_stats(PyObject *self, PyObject *args)
{
    Py_buffer st;
    osp_link_stats s;
    size_t pending;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*", &st)) return NULL;
    if (check_state(&st) != 0) {
        PyBuffer_Release(&st);
        return NULL;
    }
    s = ((osp_link_decoder *)st.buf)->stats;
    pending = ((osp_link_decoder *)st.buf)->len;
    PyBuffer_Release(&st);
    return Py_BuildValue("(kkkkkkkkkn)", (unsigned long)s.bytes, (unsigned long)s.headers, (unsigned long)s.data,
                         (unsigned long)s.crc_errors, (unsigned long)s.cobs_errors, (unsigned long)s.format_errors,
                         (unsigned long)s.overflows, (unsigned long)s.version_errors, (unsigned long)s.resyncs,
                         (Py_ssize_t)pending);
}

/* decode(state, data, out, width, cap_rows) -> (rows, consumed).  Stops when out is full. */
static PyObject *decode(PyObject *self, PyObject *args)
{
    Py_buffer st, in, out;
    Py_ssize_t width, cap;
    Py_ssize_t rows = 0;
    size_t pos = 0;
    osp_link_decoder *d;
    uint32_t *o;
    (void)self;
    if (!PyArg_ParseTuple(args, "w*y*w*nn", &st, &in, &out, &width, &cap)) return NULL;
    if (check_state(&st) != 0) goto fail;
    if (width < 8 || cap < 0 || out.len < width * cap * (Py_ssize_t)sizeof(uint32_t) || ((uintptr_t)out.buf % 4u) != 0) {
        PyErr_SetString(PyExc_ValueError, "out: an aligned uint32 buffer of at least width * cap_rows values, width >= 8");
        goto fail;
    }
    d = (osp_link_decoder *)st.buf;
    o = (uint32_t *)out.buf;
    Py_BEGIN_ALLOW_THREADS
    while (pos < (size_t)in.len && rows < cap) {
        int ev;
        uint32_t *r = o + rows * width;
        pos += osp_link_decode(d, (const uint8_t *)in.buf + pos, (size_t)in.len - pos, &ev);
        if (ev == OSP_LINK_DATA || ev == OSP_LINK_HEADER || ev == OSP_LINK_ERR_VERSION)
            memset(r, 0, (size_t)width * sizeof *r);
        if (ev == OSP_LINK_DATA) {
            const osp_link_data *f = &d->data;
            int i;
            if (4 + 4 * (Py_ssize_t)f->n_sensors > width) {
                r[0] = 4;
                r[1] = f->n_sensors;
                r[2] = f->seq;
                r[3] = f->t_us;
            } else {
                r[0] = 2;
                r[1] = f->seq;
                r[2] = f->t_us;
                r[3] = f->n_sensors;
                for (i = 0; i < f->n_sensors; i++) {
                    r[4 + 4 * i] = f->s[i].dx_total;
                    r[5 + 4 * i] = f->s[i].dy_total;
                    r[6 + 4 * i] = f->s[i].squal;
                    r[7 + 4 * i] = f->s[i].status;
                }
            }
            rows++;
        } else if (ev == OSP_LINK_HEADER) {
            const osp_link_header *h = &d->header;
            r[0] = 1;
            r[1] = h->n_sensors;
            r[2] = h->flags;
            r[3] = h->rate_mhz;
            r[4] = h->layout_id;
            r[5] = h->boot_id;
            r[6] = h->next_seq;
            r[7] = h->version;
            rows++;
        } else if (ev == OSP_LINK_ERR_VERSION) {
            r[0] = 3;
            r[1] = d->version;
            rows++;
        }
    }
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&st);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    return Py_BuildValue("(nn)", rows, (Py_ssize_t)pos);
fail:
    PyBuffer_Release(&st);
    PyBuffer_Release(&in);
    PyBuffer_Release(&out);
    return NULL;
}

static PyObject *encode_header(PyObject *self, PyObject *args)
{
    unsigned int version, n, flags;
    unsigned long rate, layout_id, boot_id, next_seq;
    osp_link_header h;
    uint8_t buf[64];
    size_t len;
    (void)self;
    if (!PyArg_ParseTuple(args, "IIIkkkk", &version, &n, &flags, &rate, &layout_id, &boot_id, &next_seq)) return NULL;
    if (version > 15 || n < 1 || n > 255 || flags > 255) {
        PyErr_SetString(PyExc_ValueError, "version 0..15, n_sensors 1..255, flags 0..255");
        return NULL;
    }
    h.version = (uint8_t)version;
    h.n_sensors = (uint8_t)n;
    h.flags = (uint8_t)flags;
    h.rate_mhz = (uint32_t)rate;
    h.layout_id = (uint32_t)layout_id;
    h.boot_id = (uint32_t)boot_id;
    h.next_seq = (uint32_t)next_seq;
    len = osp_link_encode_header(&h, buf, sizeof buf);
    return PyBytes_FromStringAndSize((const char *)buf, (Py_ssize_t)len);
}

/* encode_data(seq0, t_us u32[n], totals u32[n*N*2], squal u8[n*N], status u8[n*N], n, N,
 *             out u8[n*MAX_FRAME(N)], ends u32[n]) -> bytes written; ends[k] = end of frame k. */
static PyObject *encode_data(PyObject *self, PyObject *args)
{
    unsigned long seq0;
    Py_buffer tb, cb, qb, sb, ob, eb;
    Py_ssize_t n, ns, k;
    size_t pos = 0;
    int ok = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "ky*y*y*y*nnw*w*", &seq0, &tb, &cb, &qb, &sb, &n, &ns, &ob, &eb)) return NULL;
    if (ns < 1 || ns > OSP_LINK_MAX_SENSORS || n < 0 || tb.len < n * 4 || cb.len < n * ns * 8 || qb.len < n * ns ||
        sb.len < n * ns || eb.len < n * 4 || ob.len < n * (Py_ssize_t)OSP_LINK_MAX_FRAME ||
        ((uintptr_t)tb.buf % 4u) != 0 || ((uintptr_t)cb.buf % 4u) != 0 || ((uintptr_t)eb.buf % 4u) != 0) {
        PyErr_SetString(PyExc_ValueError, "encode_data: buffers too small, misaligned, or 1 <= N <= MAX_SENSORS violated");
        ok = 0;
    } else {
        const uint32_t *t = (const uint32_t *)tb.buf, *c = (const uint32_t *)cb.buf;
        const uint8_t *q = (const uint8_t *)qb.buf, *s = (const uint8_t *)sb.buf;
        uint32_t *ends = (uint32_t *)eb.buf;
        osp_link_data f;
        Py_BEGIN_ALLOW_THREADS
        for (k = 0; k < n; k++) {
            Py_ssize_t i;
            f.seq = (uint32_t)(seq0 + (unsigned long)k);
            f.t_us = t[k];
            f.n_sensors = (uint8_t)ns;
            for (i = 0; i < ns; i++) {
                f.s[i].dx_total = c[(k * ns + i) * 2];
                f.s[i].dy_total = c[(k * ns + i) * 2 + 1];
                f.s[i].squal = q[k * ns + i];
                f.s[i].status = s[k * ns + i];
            }
            pos += osp_link_encode_data(&f, (uint8_t *)ob.buf + pos, (size_t)ob.len - pos);
            ends[k] = (uint32_t)pos;
        }
        Py_END_ALLOW_THREADS
    }
    PyBuffer_Release(&tb);
    PyBuffer_Release(&cb);
    PyBuffer_Release(&qb);
    PyBuffer_Release(&sb);
    PyBuffer_Release(&ob);
    PyBuffer_Release(&eb);
    if (!ok) return NULL;
    return PyLong_FromSize_t(pos);
}

static PyMethodDef methods[] = {
    {"crc32c", crc32c, METH_VARARGS, "crc32c(data, crc=0) -> int: CRC-32C, continuing from crc"},
    {"decoder_size", decoder_size, METH_NOARGS, "bytes of a decoder's state"},
    {"decoder_init", decoder_init, METH_VARARGS, "decoder_init(state): start or restart a decoder"},
    {"decoder_stats", decoder_stats, METH_VARARGS,
     "decoder_stats(state) -> (bytes, headers, data, crc, cobs, format, overflows, version, resyncs, pending)"},
    {"decode", decode, METH_VARARGS, "decode(state, data, out, width, cap_rows) -> (rows, consumed)"},
    {"encode_header", encode_header, METH_VARARGS,
     "encode_header(version, n, flags, rate_mhz, layout_id, boot_id, next_seq) -> bytes"},
    {"encode_data", encode_data, METH_VARARGS,
     "encode_data(seq0, t_us, totals, squal, status, n, N, out, ends) -> bytes written"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_link", "The link protocol's C codec (csrc/osp_link.c).",
                                    -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__link(void)
{
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    if (PyModule_AddIntConstant(m, "VERSION", OSP_LINK_VERSION) < 0 ||
        PyModule_AddIntConstant(m, "MAX_SENSORS", OSP_LINK_MAX_SENSORS) < 0 ||
        PyModule_AddIntConstant(m, "MAX_FRAME", OSP_LINK_MAX_FRAME) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
