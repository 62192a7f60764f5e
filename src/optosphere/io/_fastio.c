/*
 * optosphere._fastio: numeric CSV parsing and formatting at memory speed.
 *
 * Not part of the firmware core (csrc/): this is the Python package's file path, so that a
 * one-hour 1 kHz log (3.6 M rows) reads and writes in about a second.  It uses only the
 * buffer protocol (no NumPy C API).  Python keeps the readable slow path and the exact error
 * messages: on any malformed row these functions raise ValueError and files.py locates it.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---------------------------------------------------------------- parsing */

static int is_blank(char c) { return c == ' ' || c == '\t'; }

/* Parse one field [p, end) into *out.  Empty or nan -> NaN.  Returns 0 on success. */
static int parse_field(const char *p, const char *end, double *out)
{
    while (p < end && is_blank(*p)) p++;
    while (end > p && (is_blank(end[-1]) || end[-1] == '\r')) end--;
    if (p == end) { *out = NAN; return 0; }
    {
        /* Fast path: a plain integer (what real sensors write). */
        const char *q = p;
        int neg = 0;
        int64_t v = 0;
        if (*q == '-' || *q == '+') { neg = (*q == '-'); q++; }
        if (q < end && end - q <= 18) {
            const char *d = q;
            while (d < end && *d >= '0' && *d <= '9') { v = v * 10 + (*d - '0'); d++; }
            if (d == end) { *out = (double)(neg ? -v : v); return 0; }
        }
    }
    {
        /* nan and [+-]inf, any case (the Python side refuses an infinite count by name). */
        const char *w = p;
        int neg = 0;
        if (*w == '-' || *w == '+') { neg = (*w == '-'); w++; }
        if (end - w == 3) {
            char a = (char)(w[0] | 0x20), b = (char)(w[1] | 0x20), c = (char)(w[2] | 0x20);
            if (a == 'n' && b == 'a' && c == 'n') { *out = NAN; return 0; }
            if (a == 'i' && b == 'n' && c == 'f') { *out = neg ? -INFINITY : INFINITY; return 0; }
        }
    }
    {
        /* Decimal numbers: strtod rounds correctly.  It would also take hex and "inf" words,
         * which a sensor log never holds: refuse them so the Python side can name the cell. */
        char buf[512]; /* longer cells are refused; the Python side names them */
        char *stop;
        size_t n = (size_t)(end - p);
        const char *c;
        if (n >= sizeof buf) return -1;
        for (c = p; c < end; c++) {
            if (!((*c >= '0' && *c <= '9') || *c == '.' || *c == '-' || *c == '+' || *c == 'e' || *c == 'E'))
                return -1;
        }
        memcpy(buf, p, n);
        buf[n] = '\0';
        *out = strtod(buf, &stop);
        return (stop == buf + n) ? 0 : -1;
    }
}

/* parse_table(data: bytes, ncols: int, usecols: tuple[int], out: writable buffer of doubles,
 *             max_rows: int) -> int rows
 * Lines that are blank or start with '#' are skipped.  Every other line must have ncols fields.
 * Raises ValueError("row R") with R the 0-based index of the first bad data line (the Python
 * side then finds and describes the fault exactly). */
static PyObject *parse_table(PyObject *self, PyObject *args)
{
    Py_buffer data, out;
    Py_ssize_t ncols, max_rows;
    PyObject *usecols_obj;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nOw*n", &data, &ncols, &usecols_obj, &out, &max_rows)) return NULL;
    PyObject *result = NULL;
    Py_ssize_t nuse = PySequence_Length(usecols_obj);
    int *slot = NULL; /* slot[col] = index in the output row, or -1 */
    if (nuse < 0 || ncols <= 0) goto done;
    if ((size_t)out.len < (size_t)max_rows * (size_t)nuse * sizeof(double)) {
        PyErr_SetString(PyExc_ValueError, "output buffer too small");
        goto done;
    }
    slot = (int *)PyMem_Malloc((size_t)ncols * sizeof(int));
    if (!slot) { PyErr_NoMemory(); goto done; }
    for (Py_ssize_t j = 0; j < ncols; j++) slot[j] = -1;
    for (Py_ssize_t k = 0; k < nuse; k++) {
        PyObject *o = PySequence_GetItem(usecols_obj, k);
        Py_ssize_t j = o ? PyLong_AsSsize_t(o) : -1;
        Py_XDECREF(o);
        if (j < 0 || j >= ncols) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "usecols out of range");
            goto done;
        }
        slot[j] = (int)k;
    }
    {
        const char *p = (const char *)data.buf, *end = p + data.len;
        double *o = (double *)out.buf;
        Py_ssize_t row = 0;
        int bad = 0;
        Py_BEGIN_ALLOW_THREADS
        while (p < end) {
            const char *eol = memchr(p, '\n', (size_t)(end - p));
            if (!eol) eol = end;
            const char *s = p;
            while (s < eol && (is_blank(*s) || *s == '\r')) s++;
            if (s == eol || *s == '#') { p = eol + 1; continue; }
            if (row >= max_rows) { bad = 1; break; }
            Py_ssize_t col = 0;
            const char *f = p;
            double *dst = o + row * nuse;
            for (;;) {
                const char *comma = memchr(f, ',', (size_t)(eol - f));
                const char *fe = comma ? comma : eol;
                if (col >= ncols) { bad = 1; break; }
                if (slot[col] >= 0 && parse_field(f, fe, dst + slot[col]) != 0) { bad = 1; break; }
                col++;
                if (!comma) break;
                f = comma + 1;
            }
            if (bad || col != ncols) { bad = 1; break; }
            row++;
            p = eol + 1;
        }
        Py_END_ALLOW_THREADS
        if (bad) PyErr_Format(PyExc_ValueError, "row %zd", row);
        else result = PyLong_FromSsize_t(row);
    }
done:
    PyMem_Free(slot);
    PyBuffer_Release(&data);
    PyBuffer_Release(&out);
    return result;
}

/* ---------------------------------------------------------------- formatting */

static const char DIGITS2[201] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839"
    "40414243444546474849505152535455565758596061626364656667686970717273747576777879"
    "8081828384858687888990919293949596979899";

static const double POW10[19] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9,
                                 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18};

/* Write v with `dec` decimals at p (dec < 0: "%.17g", the shortest exact form); returns the
 * end.  NaN -> nothing (an empty cell). */
static char *put_fixed(char *p, double v, int dec)
{
    if (isnan(v)) return p;
    if (dec < 0 && isfinite(v)) return p + sprintf(p, "%.17g", v);
    if (isinf(v)) {
        if (v < 0) *p++ = '-';
        memcpy(p, "inf", 3);
        return p + 3;
    }
    double a = fabs(v) * POW10[dec];
    if (a >= 9.0e18) return p + sprintf(p, "%.17g", v); /* beyond int64: rare; exact round trip */
    uint64_t u = (uint64_t)llrint(a);
    char tmp[24];
    int n = 0;
    while (u >= 100) { /* two digits per division: the writer's hot loop */
        const unsigned r = (unsigned)(u % 100);
        u /= 100;
        tmp[n++] = DIGITS2[2 * r + 1];
        tmp[n++] = DIGITS2[2 * r];
    }
    do { tmp[n++] = (char)('0' + u % 10); u /= 10; } while (u);
    while (n <= dec) tmp[n++] = '0'; /* at least one integer digit */
    int negative = v < 0;
    if (negative) {
        int nonzero = 0;
        for (int i = 0; i < n; i++) nonzero |= tmp[i] != '0';
        if (nonzero) *p++ = '-';
    }
    for (int i = n - 1; i >= 0; i--) {
        *p++ = tmp[i];
        if (i == dec && dec > 0) *p++ = '.';
    }
    return p;
}

/* format_table(data: buffer of doubles, nrows, ncols, decimals: tuple[int]) -> bytes
 * One line per row, fields joined by ',', each with its column's number of decimals
 * (0: integer, -1: 17 significant digits).  NaN is written as an empty cell. */
static PyObject *format_table(PyObject *self, PyObject *args)
{
    Py_buffer data;
    Py_ssize_t nrows, ncols;
    PyObject *dec_obj;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nnO", &data, &nrows, &ncols, &dec_obj)) return NULL;
    PyObject *result = NULL;
    int *dec = NULL;
    if ((size_t)data.len < (size_t)nrows * (size_t)ncols * sizeof(double) ||
        PySequence_Length(dec_obj) != ncols) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "shape mismatch");
        goto done;
    }
    dec = (int *)PyMem_Malloc((size_t)(ncols > 0 ? ncols : 1) * sizeof(int));
    if (!dec) { PyErr_NoMemory(); goto done; }
    size_t width = 1;
    for (Py_ssize_t j = 0; j < ncols; j++) {
        PyObject *o = PySequence_GetItem(dec_obj, j);
        long d = o ? PyLong_AsLong(o) : -1;
        Py_XDECREF(o);
        if (d < -1 || d > 18) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "decimals must be -1..18");
            goto done;
        }
        dec[j] = (int)d;
        width += 45; /* sign, 19 digits, point, 18 decimals, comma; "%.17g" needs at most 25 */
    }
    {
        size_t cap = (size_t)nrows * width + 1;
        char *text = (char *)PyMem_Malloc(cap), *p = text;
        if (!text) { PyErr_NoMemory(); goto done; }
        const double *x = (const double *)data.buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = 0; i < nrows; i++) {
            for (Py_ssize_t j = 0; j < ncols; j++) {
                if (j) *p++ = ',';
                p = put_fixed(p, x[i * ncols + j], dec[j]);
            }
            *p++ = '\n';
        }
        Py_END_ALLOW_THREADS
        /* One copy into the bytes object: the stable ABI has no in-place resize. */
        result = PyBytes_FromStringAndSize(text, (Py_ssize_t)(p - text));
        PyMem_Free(text);
    }
done:
    PyMem_Free(dec);
    PyBuffer_Release(&data);
    return result;
}

static PyMethodDef methods[] = {
    {"parse_table", parse_table, METH_VARARGS, "Parse numeric CSV rows into a float64 buffer."},
    {"format_table", format_table, METH_VARARGS, "Format a float64 table as CSV rows."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastio",
                                    "Numeric CSV parsing and formatting (optosphere's file path).", -1,
                                    methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastio(void) { return PyModule_Create(&module); }
