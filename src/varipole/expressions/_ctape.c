/* The expression tape's interpreter in C: varipole.expressions._tape's VM without numba.
 *
 * A tape (see _tape.py) is a flat program recorded from numpy's own walk of an
 * expression tree: rows (opcode, destination, x, y, w) over slots, slot 0
 * holding t and slots 1..k the constants. This file runs it over blocks of
 * BLOCK times that stay in cache, one loop per instruction, with numpy's
 * kernels: IEEE arithmetic, the C library's real functions and pow, its C99
 * complex functions (as numpy calls them), numpy's complex division and small
 * integer complex powers, and complex products fused (fma) exactly when numpy's
 * are (the `fused` argument). _tape.reproduced checks every kernel against numpy
 * on probe values before a tape uses it. The block runners are also exported as a C API (the capsule VM, see
 * _tape_vm.h), with which varipole._ckernels computes a flatness law's reference rows without Python between.
 *
 * Built with -ffp-contract=off: no multiply-add is fused unless written as fma.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <complex.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#include "_tape_vm.h"

/* The opcodes of _tape.py, in its order. */
enum { ADD, MUL, DIV, POW, SIN, COS, TAN, EXP, LOG, SQRT, MULADD, MULADDC, N_OPS };

/* Times per block (_tape.BLOCK). */
#define BLOCK 256

typedef double complex cplx;
#ifndef CMPLX /* C11's; GCC and Clang have the builtin */
#define CMPLX(x, y) __builtin_complex((double)(x), (double)(y))
#endif

static inline cplx cmul_plain(cplx a, cplx b) {
    const double ar = creal(a), ai = cimag(a), br = creal(b), bi = cimag(b);
    return CMPLX(ar * br - ai * bi, ar * bi + ai * br);
}

/* numpy's SIMD complex product on FMA hardware (a the first operand). */
static inline cplx cmul_fused(cplx a, cplx b) {
    const double ar = creal(a), ai = cimag(a), br = creal(b), bi = cimag(b);
    return CMPLX(fma(ar, br, -(ai * bi)), fma(ar, bi, ai * br));
}

/* numpy's complex division (Smith's method with a reciprocal). */
static inline cplx cdiv_np(cplx a, cplx b) {
    const double ar = creal(a), ai = cimag(a), br = creal(b), bi = cimag(b);
    const double abs_br = fabs(br), abs_bi = fabs(bi);
    if (abs_br >= abs_bi) {
        if (abs_br == 0 && abs_bi == 0) return CMPLX(ar / abs_br, ai / abs_bi);
        const double rat = bi / br, scl = 1.0 / (br + bi * rat);
        return CMPLX((ar + ai * rat) * scl, (ai - ar * rat) * scl);
    }
    const double rat = br / bi, scl = 1.0 / (bi + br * rat);
    return CMPLX((ar * rat + ai) * scl, (ai * rat - ar) * scl);
}

/* numpy's npy_cpow: small integer powers by unfused products, else the C library's cpow. */
static cplx cpow_np(cplx a, cplx b) {
    const double br = creal(b), bi = cimag(b);
    if (br == 0 && bi == 0) return CMPLX(1.0, 0.0);
    if (creal(a) == 0 && cimag(a) == 0) return br > 0 ? CMPLX(0.0, 0.0) : CMPLX(NAN, NAN);
    if (bi == 0 && br > -100 && br < 100 && (double)(long)br == br) {
        long n = (long)br;
        if (n == 1) return a;
        if (n == 2) return cmul_plain(a, a);
        if (n == 3) return cmul_plain(a, cmul_plain(a, a));
        long m = labs(n), mask = 1;
        cplx acc = CMPLX(1.0, 0.0), p = a;
        for (;;) {
            if (m & mask) acc = cmul_plain(acc, p);
            mask <<= 1;
            if (m < mask) break;
            p = cmul_plain(p, p);
        }
        return br < 0 ? cdiv_np(CMPLX(1.0, 0.0), acc) : acc;
    }
    return cpow(a, b);
}

/* One loop per instruction over the m times of a block; r holds slot s at r[s * BLOCK]. */
#define LOOP(expr)                                                                                                 \
    for (int i = 0; i < m; i++) Z[i] = (expr)

/* The real program twice where the compiler can choose at load time (GCC, x86-64 Linux): with AVX2 (four times per
 * instruction) and without; the same bits (no fused multiply-add either way). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define WIDE __attribute__((target_clones("avx2", "default")))
#else
#define WIDE
#endif

static WIDE void run_real(const int64_t *code, Py_ssize_t n_code, double *r, int m, Py_ssize_t nc) {
    for (Py_ssize_t k = 0; k < n_code; k++) {
        const int64_t *c = code + 5 * k;
        double *Z = r + c[1] * BLOCK;
        const double *X = r + c[2] * BLOCK, *Y = r + c[3] * BLOCK, *W = r + c[4] * BLOCK;
        switch (c[0]) {
        case MULADD: { const double a = X[0]; LOOP(W[i] + a * Y[i]); break; }
        case MULADDC: { const double a = X[0], b = W[0]; LOOP(a * Y[i] + b); break; }
        case ADD:
            if (c[3] > 0 && c[3] <= nc) { const double b = Y[0]; LOOP(X[i] + b); }
            else LOOP(X[i] + Y[i]);
            break;
        case MUL:
            if (c[2] > 0 && c[2] <= nc) { const double a = X[0]; LOOP(a * Y[i]); }
            else LOOP(X[i] * Y[i]);
            break;
        case DIV: LOOP(X[i] / Y[i]); break;
        case POW: LOOP(pow(X[i], Y[i])); break;
        case SIN: LOOP(sin(X[i])); break;
        case COS: LOOP(cos(X[i])); break;
        case TAN: LOOP(tan(X[i])); break;
        case EXP: LOOP(exp(X[i])); break;
        case LOG: LOOP(log(X[i])); break;
        default: LOOP(sqrt(X[i])); break;
        }
    }
}

/* The complex program; `fused` a constant in each caller, so that its branches fold. */
static inline __attribute__((always_inline)) void complex_program(const int64_t *code, Py_ssize_t n_code, cplx *r,
                                                                  int m, const int fused) {
    for (Py_ssize_t k = 0; k < n_code; k++) {
        const int64_t *c = code + 5 * k;
        cplx *Z = r + c[1] * BLOCK;
        const cplx *X = r + c[2] * BLOCK, *Y = r + c[3] * BLOCK, *W = r + c[4] * BLOCK;
        switch (c[0]) {
        case MULADD: {
            const cplx a = X[0];
            if (fused) LOOP(W[i] + cmul_fused(a, Y[i])); else LOOP(W[i] + cmul_plain(a, Y[i]));
            break;
        }
        case MULADDC: {
            const cplx a = X[0], b = W[0];
            if (fused) LOOP(cmul_fused(a, Y[i]) + b); else LOOP(cmul_plain(a, Y[i]) + b);
            break;
        }
        case ADD: LOOP(X[i] + Y[i]); break; /* complex sums: component-wise, exact as numpy's */
        case MUL:
            if (fused) LOOP(cmul_fused(X[i], Y[i])); else LOOP(cmul_plain(X[i], Y[i]));
            break;
        case DIV: LOOP(cdiv_np(X[i], Y[i])); break;
        case POW: LOOP(cpow_np(X[i], Y[i])); break;
        case SIN: LOOP(csin(X[i])); break;
        case COS: LOOP(ccos(X[i])); break;
        case TAN: LOOP(ctan(X[i])); break;
        case EXP: LOOP(cexp(X[i])); break;
        case LOG: LOOP(clog(X[i])); break;
        default: LOOP(csqrt(X[i])); break;
        }
    }
}

static WIDE void run_plain(const int64_t *code, Py_ssize_t n_code, cplx *r, int m) { complex_program(code, n_code, r, m, 0); }

/* Fused products: where the processor has FMA (numpy fuses only there), compiled for it, so that fma is one
 * instruction rather than a call into the C library (whose result is the same, exactly rounded). */
#if defined(__GNUC__) && defined(__x86_64__)
__attribute__((target("avx2,fma"))) static void run_fused_fma(const int64_t *code, Py_ssize_t n_code, cplx *r, int m) {
    complex_program(code, n_code, r, m, 1);
}
#endif
static void run_fused(const int64_t *code, Py_ssize_t n_code, cplx *r, int m) {
#if defined(__GNUC__) && defined(__x86_64__)
    if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
        run_fused_fma(code, n_code, r, m);
        return;
    }
#endif
    complex_program(code, n_code, r, m, 1);
}

static void run_complex(const int64_t *code, Py_ssize_t n_code, double *r, int m, int fused) {
    if (fused) run_fused(code, n_code, (cplx *)r, m);
    else run_plain(code, n_code, (cplx *)r, m);
}

static int valid(const int64_t *code, Py_ssize_t n_code, Py_ssize_t nc, Py_ssize_t n_slots) {
    if (n_slots < 1 + nc) return 0;
    for (Py_ssize_t k = 0; k < n_code; k++) {
        const int64_t *row = code + 5 * k;
        if (row[0] < 0 || row[0] >= N_OPS || row[1] <= nc || row[1] >= n_slots) return 0; /* t, constants: read-only */
        for (int j = 2; j < 5; j++)
            if (row[j] < 0 || row[j] >= n_slots) return 0;
    }
    return 1;
}

static void block_init(double *r, const double *constants, Py_ssize_t nc, int width) {
    for (Py_ssize_t s = 0; s < nc; s++)
        for (int i = 0; i < BLOCK; i++)
            for (int w = 0; w < width; w++) r[((1 + s) * BLOCK + i) * width + w] = constants[s * width + w];
}

static const tape_vm VM = {BLOCK, valid, block_init, run_real, run_complex};

/* Slot `src` of a block (m times, `width` doubles each) into column `col` of out (rows of n_cols values of
 * `ow` doubles): real into real, complex into complex, real into complex (imaginary part 0). */
static void store_column(const double *src, int width, double *dst, Py_ssize_t n_cols, int ow, int m) {
    const Py_ssize_t step = n_cols * ow;
    if (ow == width) {
        if (width == 1) for (int i = 0; i < m; i++) dst[i * step] = src[i];
        else for (int i = 0; i < m; i++) dst[i * step] = src[2 * i], dst[i * step + 1] = src[2 * i + 1];
    } else {
        for (int i = 0; i < m; i++) dst[i * step] = src[i], dst[i * step + 1] = 0.0;
    }
}

static PyArrayObject *contiguous(PyObject *obj, int type, int ndim, const char *what) {
    if (!PyArray_Check(obj) || PyArray_TYPE((PyArrayObject *)obj) != type || PyArray_NDIM((PyArrayObject *)obj) != ndim ||
        !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)obj)) {
        PyErr_Format(PyExc_TypeError, "run: %s must be a C-contiguous %d-D numpy array of %s", what, ndim,
                     type == NPY_INT64 ? "int64" : type == NPY_DOUBLE ? "float64" : "complex128");
        return NULL;
    }
    return (PyArrayObject *)obj;
}

/* run(code, constants, n_slots, roots, columns, t, out, fused): out[:, columns[j]] = slot roots[j] of the
 * program run at every time of t. code (n, 5) int64; constants (k,) float64 (a real tape) or complex128;
 * t (N,) float64 or, for a complex tape, complex128; out (N, c) float64 or complex128 (complex for a
 * complex tape). Every slot and column is checked, so no program can read or write out of bounds. */
static PyObject *py_run(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "run takes 8 arguments");
        return NULL;
    }
    PyArrayObject *code = contiguous(args[0], NPY_INT64, 2, "code");
    if (code == NULL) return NULL;
    const int is_complex = PyArray_Check(args[1]) && PyArray_TYPE((PyArrayObject *)args[1]) == NPY_CDOUBLE;
    PyArrayObject *constants = contiguous(args[1], is_complex ? NPY_CDOUBLE : NPY_DOUBLE, 1, "constants");
    if (constants == NULL) return NULL;
    const Py_ssize_t n_slots = PyLong_AsSsize_t(args[2]);
    if (n_slots == -1 && PyErr_Occurred()) return NULL;
    PyArrayObject *roots = contiguous(args[3], NPY_INT64, 1, "roots"), *columns = NULL, *t = NULL, *out = NULL;
    if (roots == NULL || (columns = contiguous(args[4], NPY_INT64, 1, "columns")) == NULL) return NULL;
    const int t_complex = PyArray_Check(args[5]) && PyArray_TYPE((PyArrayObject *)args[5]) == NPY_CDOUBLE;
    if (t_complex && !is_complex) {
        PyErr_SetString(PyExc_TypeError, "run: a real tape takes float64 times");
        return NULL;
    }
    if ((t = contiguous(args[5], t_complex ? NPY_CDOUBLE : NPY_DOUBLE, 1, "t")) == NULL) return NULL;
    const int out_complex = PyArray_Check(args[6]) && PyArray_TYPE((PyArrayObject *)args[6]) == NPY_CDOUBLE;
    if (is_complex && !out_complex) {
        PyErr_SetString(PyExc_TypeError, "run: a complex tape writes complex128 results");
        return NULL;
    }
    if ((out = contiguous(args[6], out_complex ? NPY_CDOUBLE : NPY_DOUBLE, 2, "out")) == NULL) return NULL;
    if (!PyArray_ISWRITEABLE(out)) {
        PyErr_SetString(PyExc_ValueError, "run: out must be writable");
        return NULL;
    }
    const int fused = PyObject_IsTrue(args[7]);
    if (fused < 0) return NULL;

    const Py_ssize_t n_code = PyArray_DIM(code, 0), nc = PyArray_DIM(constants, 0), n = PyArray_DIM(t, 0);
    const Py_ssize_t n_roots = PyArray_DIM(roots, 0), n_cols = PyArray_DIM(out, 1);
    const int64_t *c = PyArray_DATA(code), *rt = PyArray_DATA(roots), *col = PyArray_DATA(columns);
    if (PyArray_DIM(code, 1) != 5 || n_slots < 1 + nc || PyArray_DIM(columns, 0) != n_roots || PyArray_DIM(out, 0) != n) {
        PyErr_SetString(PyExc_ValueError, "run: needs code (n, 5), n_slots > len(constants), one column per root, "
                                          "out (len(t), c)");
        return NULL;
    }
    if (!valid(c, n_code, nc, n_slots)) {
        PyErr_SetString(PyExc_ValueError, "run: an instruction with an unknown opcode or a slot out of range");
        return NULL;
    }
    for (Py_ssize_t j = 0; j < n_roots; j++) {
        if (rt[j] < 0 || rt[j] >= n_slots || col[j] < 0 || col[j] >= n_cols) {
            PyErr_SetString(PyExc_ValueError, "run: a root slot or column out of range");
            return NULL;
        }
    }

    const int width = is_complex ? 2 : 1;
    double *r = malloc(sizeof(double) * (size_t)(n_slots * width * BLOCK));
    if (r == NULL) return PyErr_NoMemory();
    const double *cd = PyArray_DATA(constants), *td = PyArray_DATA(t);
    double *od = PyArray_DATA(out);
    Py_BEGIN_ALLOW_THREADS
    block_init(r, cd, nc, width);
    for (Py_ssize_t start = 0; start < n; start += BLOCK) {
        const int m = (int)(n - start < BLOCK ? n - start : BLOCK);
        for (int i = 0; i < m; i++) {
            if (!is_complex) r[i] = td[start + i];
            else {
                r[2 * i] = t_complex ? td[2 * (start + i)] : td[start + i];
                r[2 * i + 1] = t_complex ? td[2 * (start + i) + 1] : 0.0;
            }
        }
        if (!is_complex) run_real(c, n_code, r, m, nc);
        else run_complex(c, n_code, r, m, fused);
        const int ow = out_complex ? 2 : 1;
        for (Py_ssize_t j = 0; j < n_roots; j++)
            store_column(r + rt[j] * BLOCK * width, width, od + (start * n_cols + col[j]) * ow, n_cols, ow, m);
    }
    Py_END_ALLOW_THREADS
    free(r);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"run", (PyCFunction)(void (*)(void))py_run, METH_FASTCALL,
     "run(code, constants, n_slots, roots, columns, t, out, fused): evaluate a tape at every time"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ctape", "The expression tape's interpreter.", -1, methods};

PyMODINIT_FUNC PyInit__ctape(void) {
    import_array();
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    PyObject *vm = PyCapsule_New((void *)&VM, TAPE_VM_CAPSULE, NULL);
    if (PyModule_AddIntConstant(m, "BLOCK", BLOCK) < 0 || vm == NULL || PyModule_AddObject(m, "VM", vm) < 0) {
        Py_XDECREF(vm);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
