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
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---------------------------------------------------------------- parsing */

static int is_blank(char c) { return c == ' ' || c == '\t'; }

static const double PARSE_POW10[19] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9,
                                       1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18};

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
                if (col >= ncols) { bad = 1; break; }
                if (slot[col] >= 0) {
                    /* Inline fast path: a plain integer of at most 18 digits ended by ',' or
                     * the line end (what loggers write for counts); anything else -- a
                     * decimal point, blanks, CR, an empty cell -- goes to parse_field. */
                    const char *q = f;
                    int neg = 0;
                    if (q < eol && (*q == '-' || *q == '+')) { neg = (*q == '-'); q++; }
                    const char *d0 = q;
                    int64_t v = 0;
                    while (q < eol && (unsigned)(*q - '0') < 10u && q - d0 < 18) { v = v * 10 + (*q - '0'); q++; }
                    int frac = 0;
                    if (q < eol && *q == '.' && q > d0) {
                        /* A decimal (t): its digits as an integer m < 2^53 over 10^frac, frac
                         * <= 18: both exact doubles, so the one division rounds correctly --
                         * the double strtod gives (Clinger's fast path). */
                        const char *e0 = ++q;
                        while (q < eol && (unsigned)(*q - '0') < 10u && (q - d0) - 1 < 18) { v = v * 10 + (*q - '0'); q++; }
                        frac = (int)(q - e0);
                        if (frac == 0 || v > 9007199254740992LL) q = d0; /* "5." or too many digits: the slow path */
                    }
                    if (q > d0 && (q == eol || *q == ',')) {
                        dst[slot[col]] = frac ? (neg ? -(double)v : (double)v) / PARSE_POW10[frac]
                                              : (double)(neg ? -v : v);
                        col++;
                        if (q == eol) break;
                        f = q + 1;
                        continue;
                    }
                }
                const char *comma = memchr(f, ',', (size_t)(eol - f));
                const char *fe = comma ? comma : eol;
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

/* Exactly eight digits of v < 10^8 at p (leading zeros kept). */
static inline void put8(char *p, uint32_t v)
{
    const uint32_t hi = v / 10000u, lo = v % 10000u;
    const uint32_t a = hi / 100u, b = hi % 100u, c = lo / 100u, d = lo % 100u;
    memcpy(p, DIGITS2 + 2 * a, 2);
    memcpy(p + 2, DIGITS2 + 2 * b, 2);
    memcpy(p + 4, DIGITS2 + 2 * c, 2);
    memcpy(p + 6, DIGITS2 + 2 * d, 2);
}

/* The digits of u at p; returns the end. */
static char *put_uint(char *p, uint64_t u)
{
    if (u < 10) { *p++ = (char)('0' + u); return p; } /* the common small whole parts */
    if (u < 100) { memcpy(p, DIGITS2 + 2 * u, 2); return p + 2; }
    char tmp[24];
    int n = 0;
    while (u >= 100) { /* two digits per division: the writer's hot loop */
        const unsigned r = (unsigned)(u % 100);
        u /= 100;
        tmp[n++] = DIGITS2[2 * r + 1];
        tmp[n++] = DIGITS2[2 * r];
    }
    do { tmp[n++] = (char)('0' + u % 10); u /= 10; } while (u);
    while (n) *p++ = tmp[--n];
    return p;
}

/* u / 10^dec written with exactly `dec` decimals (at least one integer digit). */
static char *put_scaled(char *p, uint64_t u, int dec, int negative)
{
    char tmp[24];
    int n = 0;
    while (u >= 100) { /* two digits per division: the writer's hot loop */
        const unsigned r = (unsigned)(u % 100);
        u /= 100;
        tmp[n++] = DIGITS2[2 * r + 1];
        tmp[n++] = DIGITS2[2 * r];
    }
    do { tmp[n++] = (char)('0' + u % 10); u /= 10; } while (u);
    while (n <= dec) tmp[n++] = '0';
    if (negative) *p++ = '-';
    for (int i = n - 1; i >= 0; i--) {
        *p++ = tmp[i];
        if (i == dec && dec > 0) *p++ = '.';
    }
    return p;
}

/* The integer nearest x (ties to even, the default rounding mode) for 0 <= x < 2^52: adding
 * 2^52 leaves no fraction bits, so the addition rounds.  libm's nearbyint is a function call
 * on baseline x86-64 (no SSE4.1 round instruction), the writer's most frequent operation. */
static inline double round_small(double x)
{
    const double two52 = 4503599627370496.0; /* (x + c) - c is no identity in IEEE: not folded */
    return (x + two52) - two52;
}

/* 2^53: integers below it are exact doubles, so u / 10^dec (dec <= 18, 10^dec exact for
 * dec <= 22) is one correctly rounded division -- the same double strtod gives for the text
 * "u" with the point `dec` digits from the right.  That makes the round-trip test exact
 * without reading the text back. */
#define EXACT_INT 9007199254740992.0

/* An integer u with u / 10^dec == a exactly, if one exists (then 1, else 0).  The nearest
 * integer to the exact a 10^dec is the best candidate; the rounded product is at most one
 * off it (a 10^dec < 2^53), so r - 1, r, r + 1 cover it. */
static int reads_back(double a, int dec, uint64_t *u)
{
    const double s = a * POW10[dec];
    const double r = s < 4503599627370496.0 ? round_small(s) : nearbyint(s);
    if (r / POW10[dec] == a) { *u = (uint64_t)r; return 1; }
    /* Below 2^52 s is within 1/4 of the exact product: far from a half, r was the nearest. */
    if (s < EXACT_INT / 2 && fabs(s - r) < 0.25) return 0;
    if ((r + 1.0) / POW10[dec] == a) { *u = (uint64_t)(r + 1.0); return 1; }
    if (r >= 1.0 && (r - 1.0) / POW10[dec] == a) { *u = (uint64_t)(r - 1.0); return 1; }
    return 0;
}

/* The shortest text that reads back (strtod) to exactly v.  Fixed notation with the fewest
 * decimals when the scaled value stays below 2^53 (time stamps, counts and angles at their
 * usual magnitudes); otherwise %.15g, %.16g, %.17g, the first that reads back (%.17g
 * always does).  DBL_DIG = 15 makes the first success the shortest (subnormals aside). */
static char *put_shortest(char *p, double v)
{
    const double a = fabs(v);
    if (a == 0.0) { /* keep the sign: -0 is a different double */
        if (signbit(v)) *p++ = '-';
        *p++ = '0';
        return p;
    }
    if (a < EXACT_INT && a >= 1e-4) {
        /* If dec decimals read back, so do dec + 1 (the same number with a trailing zero):
         * the few short cases one by one, then a bisection up to the last exact scale. */
        uint64_t u;
        int hi = 0;
        while (hi < 18 && a * POW10[hi + 1] < EXACT_INT) hi++;
        for (int dec = 0; dec <= 3 && dec <= hi; dec++)
            if (reads_back(a, dec, &u)) return put_scaled(p, u, dec, v < 0);
        if (hi > 3 && reads_back(a, hi, &u)) {
            int lo = 3; /* invariant: lo fails, hi reads back with u */
            while (hi - lo > 1) {
                const int mid = (lo + hi) / 2;
                uint64_t um;
                if (reads_back(a, mid, &um)) { hi = mid; u = um; }
                else lo = mid;
            }
            return put_scaled(p, u, hi, v < 0);
        }
    }
    for (int prec = 15; prec <= 16; prec++) {
        const int n = sprintf(p, "%.*g", prec, v);
        if (strtod(p, NULL) == v) return p + n;
    }
    return p + sprintf(p, "%.17g", v);
}

/* The integer nearest the exact product x 10^dec, ties to even, as printf rounds (x >= 0,
 * x 10^dec < 2^52).  a = fl(x 10^dec) is within half an ulp of the product (10^dec is
 * exact for dec <= 22); fma gives the residual exactly, so the decision at a half is exact. */
static double round_scaled(double x, int dec)
{
    const double a = x * POW10[dec];
    const double e = fma(x, POW10[dec], -a); /* x 10^dec = a + e exactly */
    double r = round_small(a);
    const double d = a - r; /* exact: |d| <= 1/2 and a < 2^52 */
    const double hi = d - 0.5, lo = d + 0.5;
    if (hi > -e) r += 1.0;                                   /* above r + 1/2 */
    else if (hi == -e) r += (fmod(r, 2.0) != 0.0) ? 1.0 : 0.0; /* exactly r + 1/2 */
    else if (lo < -e) r -= 1.0;                              /* below r - 1/2 */
    else if (lo == -e) r -= (fmod(r, 2.0) != 0.0) ? 1.0 : 0.0; /* exactly r - 1/2 */
    return r;
}

/* Write v with `dec` decimals at p, exactly as printf("%.*f") rounds it (dec < 0: the
 * shortest text that reads back to v); returns the end.  NaN -> nothing (an empty cell).
 * Unlike printf, a value that rounds to zero is written without a minus sign. */
static char *put_fixed(char *p, double v, int dec)
{
    if (isnan(v)) return p;
    if (isinf(v)) {
        if (v < 0) *p++ = '-';
        memcpy(p, "inf", 3);
        return p + 3;
    }
    if (dec < 0) return put_shortest(p, v);
    const double x = fabs(v);
    if (x >= 1.8e19) return put_shortest(p, v); /* more than 20 digits: rare; exact round trip */
    /* Integer part and fraction separately: the fraction x - I is exact, and I 10^dec is an
     * integer, so the rounding is decided by the fraction alone (epoch time stamps of
     * 1.7e9 s keep all their digits). */
    uint64_t whole = (uint64_t)x;
    const double frac = x - (double)whole;
    if (frac * POW10[dec] >= EXACT_INT / 2) { /* dec >= 16: beyond the exact rounding */
        char *q = p;
        const int n = sprintf(p, "%.*f", dec, v);
        if (p[0] == '-') { /* drop the sign of a zero, as above */
            int nonzero = 0;
            for (int i = 1; i < n; i++) nonzero |= (p[i] >= '1' && p[i] <= '9');
            if (!nonzero) { memmove(p, p + 1, (size_t)n - 1); return p + n - 1; }
        }
        return q + n;
    }
    if (dec == 0) { /* ties go to the even integer: the whole part's parity decides */
        if (x < EXACT_INT / 2) whole = (uint64_t)round_scaled(x, 0);
        return put_uint(v < 0 && whole ? (*p = '-', p + 1) : p, whole);
    }
    uint64_t f = (uint64_t)round_scaled(frac, dec);
    if ((double)f >= POW10[dec]) { whole += 1; f = 0; }
    if (v < 0 && (whole | f)) *p++ = '-';
    p = put_uint(p, whole);
    if (dec > 0) {
        *p++ = '.';
        char *end = p + dec;
        char *c = end;
        /* Eight digits at a time in 32-bit arithmetic (f < 10^18). */
        while (c - p >= 8) {
            put8(c - 8, (uint32_t)(f % 100000000u));
            f /= 100000000u;
            c -= 8;
        }
        {
            uint32_t g = (uint32_t)f;
            while (c - p >= 2) {
                const unsigned r = g % 100;
                g /= 100;
                c -= 2;
                c[0] = DIGITS2[2 * r];
                c[1] = DIGITS2[2 * r + 1];
            }
            if (c > p) *--c = (char)('0' + g % 10);
        }
        p = end;
    }
    return p;
}

/* Widest text put_fixed writes for `dec` decimals, with the separator after it. */
static size_t cell_bound(int dec) { return dec < 0 ? 26 : (size_t)(23 + dec); }

/* The columns' decimals (0: integer, -1: the shortest text that reads back to the same
 * double) from a sequence of ncols ints, into a PyMem_Malloc'ed array the caller frees;
 * *row_bound gets the bytes a row may need.  NULL with a Python error when one is bad. */
static int *read_decimals(PyObject *dec_obj, Py_ssize_t ncols, size_t *row_bound)
{
    if (PySequence_Length(dec_obj) != ncols) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "one decimals value per column");
        return NULL;
    }
    int *dec = (int *)PyMem_Malloc((size_t)(ncols > 0 ? ncols : 1) * sizeof(int));
    if (!dec) { PyErr_NoMemory(); return NULL; }
    size_t bound = 1;
    for (Py_ssize_t j = 0; j < ncols; j++) {
        PyObject *o = PySequence_GetItem(dec_obj, j);
        long d = o ? PyLong_AsLong(o) : -1;
        Py_XDECREF(o);
        if (d < -1 || d > 18) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "decimals must be -1..18");
            PyMem_Free(dec);
            return NULL;
        }
        dec[j] = (int)d;
        bound += cell_bound(dec[j]);
    }
    *row_bound = bound;
    return dec;
}

/* format_columns(parts: tuple of buffers, widths: tuple[int], kinds: tuple[int], decimals: tuple[int],
 *                start: int, stop: int, out: writable buffer) -> int bytes
 * Rows start..stop of a table given as column blocks side by side -- part b is a C-contiguous
 * (n, widths[b]) array of float64 (kind 0) or int64 (kind 1) -- as CSV lines into `out`
 * (which must hold (stop - start) times the row bound, row_bound() below): one line per row,
 * fields joined by ',', each with its column's decimals (read_decimals); NaN is an empty cell.
 * No table is assembled first (an attitude file's columns come from several arrays), and
 * the caller writes `out` as it is (no bytes object, no copy). */
#define MAX_PARTS 64
static PyObject *format_columns(PyObject *self, PyObject *args)
{
    PyObject *parts_obj, *widths_obj, *kinds_obj, *dec_obj;
    Py_ssize_t start, stop;
    Py_buffer out;
    (void)self;
    if (!PyArg_ParseTuple(args, "OOOOnnw*", &parts_obj, &widths_obj, &kinds_obj, &dec_obj, &start, &stop, &out))
        return NULL;
    PyObject *result = NULL;
    Py_buffer bufs[MAX_PARTS];
    int width[MAX_PARTS], kind[MAX_PARTS];
    int *dec = NULL;
    Py_ssize_t nparts = PySequence_Length(parts_obj), got = 0, ncols = 0;
    if (nparts < 0) goto done;
    if (nparts > MAX_PARTS || PySequence_Length(widths_obj) != nparts || PySequence_Length(kinds_obj) != nparts ||
        start < 0 || stop < start) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "parts, widths and kinds do not match");
        goto done;
    }
    for (Py_ssize_t b = 0; b < nparts; b++) {
        PyObject *w = PySequence_GetItem(widths_obj, b), *k = PySequence_GetItem(kinds_obj, b);
        width[b] = w ? (int)PyLong_AsLong(w) : -1;
        kind[b] = k ? (int)PyLong_AsLong(k) : -1;
        Py_XDECREF(w);
        Py_XDECREF(k);
        if (PyErr_Occurred()) goto done;
        if (width[b] < 1 || (kind[b] != 0 && kind[b] != 1)) {
            PyErr_SetString(PyExc_ValueError, "bad width or kind");
            goto done;
        }
        ncols += width[b];
    }
    for (; got < nparts; got++) {
        PyObject *o = PySequence_GetItem(parts_obj, got);
        int ok = o ? PyObject_GetBuffer(o, &bufs[got], PyBUF_C_CONTIGUOUS) : -1;
        Py_XDECREF(o);
        if (ok < 0) goto done;
        if ((size_t)bufs[got].len < (size_t)stop * (size_t)width[got] * 8u) {
            got++;
            PyErr_SetString(PyExc_ValueError, "a part has fewer rows than stop");
            goto done;
        }
    }
    size_t row_bound = 0;
    dec = read_decimals(dec_obj, ncols, &row_bound);
    if (!dec) goto done;
    if ((size_t)out.len < (size_t)(stop - start) * row_bound) {
        PyErr_SetString(PyExc_ValueError, "output buffer too small");
        goto done;
    }
    {
        char *const text = (char *)out.buf;
        char *p = text;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t i = start; i < stop; i++) {
            int j = 0;
            for (Py_ssize_t b = 0; b < nparts; b++) {
                const int w = width[b];
                if (kind[b] == 0) {
                    const double *x = (const double *)bufs[b].buf + (size_t)i * (size_t)w;
                    for (int c = 0; c < w; c++, j++) {
                        if (j) *p++ = ',';
                        p = put_fixed(p, x[c], dec[j]);
                    }
                } else {
                    const int64_t *x = (const int64_t *)bufs[b].buf + (size_t)i * (size_t)w;
                    for (int c = 0; c < w; c++, j++) {
                        if (j) *p++ = ',';
                        if (dec[j] == 0) {
                            const int64_t v = x[c];
                            if (v < 0) *p++ = '-';
                            p = put_uint(p, v < 0 ? (uint64_t)0 - (uint64_t)v : (uint64_t)v);
                        } else {
                            p = put_fixed(p, (double)x[c], dec[j]);
                        }
                    }
                }
            }
            *p++ = '\n';
        }
        Py_END_ALLOW_THREADS
        result = PyLong_FromSsize_t((Py_ssize_t)(p - text));
    }
done:
    for (Py_ssize_t b = 0; b < got; b++) PyBuffer_Release(&bufs[b]);
    PyMem_Free(dec);
    PyBuffer_Release(&out);
    return result;
}

/* row_bound(decimals: tuple[int]) -> int: bytes format_columns may need per row. */
static PyObject *row_bound(PyObject *self, PyObject *args)
{
    PyObject *dec_obj;
    (void)self;
    if (!PyArg_ParseTuple(args, "O", &dec_obj)) return NULL;
    Py_ssize_t n = PySequence_Length(dec_obj);
    if (n < 0) return NULL;
    size_t bound = 0;
    int *dec = read_decimals(dec_obj, n, &bound);
    if (!dec) return NULL;
    PyMem_Free(dec);
    return PyLong_FromSize_t(bound);
}

static PyMethodDef methods[] = {
    {"format_columns", format_columns, METH_VARARGS, "Format column blocks as CSV rows into a buffer."},
    {"row_bound", row_bound, METH_VARARGS, "Bytes per row format_columns may need."},
    {"parse_table", parse_table, METH_VARARGS, "Parse numeric CSV rows into a float64 buffer."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastio",
                                    "Numeric CSV parsing and formatting (optosphere's file path).", -1,
                                    methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__fastio(void) { return PyModule_Create(&module); }
