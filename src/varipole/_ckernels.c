/* The C backend: the RK4 loop and the one-robot law over the kernels of _ckernels_gen.h.
 *
 * The models and laws are not written here: _ckernels_gen.h is generated from
 * the Python kernels (varipole/_kernels.py and the baselines') by
 * varipole/_cgen.py. This file holds what numba's loop holds in varipole/_jit.py:
 * the classical RK4 step over a batch of robots, in the order of its _rk4_batch
 * (blocks of robots, the heading's cosine and sine rotated to the inner stages),
 * on one thread or several (pthreads; the results do not depend on how many),
 * and the entry points Python calls with numpy arrays (read
 * through numpy's C API: the buffer protocol costs about 0.3 us per array).
 * It also computes the flatness laws' reference rows (their expression tapes,
 * run by varipole.expressions._ctape's interpreter through its C API, and the
 * synthesis of _synthesis.py translated), alone or on a second thread beside
 * the RK4 loop (rk4_flat).
 *
 * Built with -ffp-contract=off: no fused multiply-add, so the results do not
 * depend on the processor (AVX-512 or not).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stddef.h>
#include <pthread.h>
#include <time.h>
#include <errno.h>
#include <stdint.h>

#include "expressions/_tape_vm.h"

typedef void (*law_fn)(const double *, const double *, const double *, const double *, double, double,
                       double *, double *);
typedef void (*plant_fn)(const double *, const double *, const double *, double, double, double *);

/* A law, with how many entries it reads of p, r, y, c and writes of u and c'. */
typedef struct {
    const char *name;
    law_fn f;
    int n_p, n_r, n_y, n_c, n_u, n_cd;
} law_entry;

/* A plant, with how many entries it reads of p, y, u and writes of y'. */
typedef struct {
    const char *name;
    plant_fn f;
    int n_p, n_y, n_u, n_dy;
} plant_entry;

/* An array as the translated synthesis sees it: data, shape and strides (in elements), up to 3 axes. */
typedef struct {
    double *p;
    long sh[3];
    long st[3];
} arr;

/* numpy's maximum and minimum: NaN in, NaN out (C's fmax would drop it); of equal numbers the first, as numpy.
 * Written as one select on an ordered comparison or a NaN test of the second, which the compiler vectorises
 * (written with a NaN test of the first it becomes an unordered comparison that GCC 12 does not). */
static inline double np_maximum(double a, double b) { return ((a < b) | (b != b)) ? b : a; }
static inline double np_minimum(double a, double b) { return ((b < a) | (b != b)) ? b : a; }

#include "_ckernels_gen.h"

/* Largest state (plant and law) one robot may have. */
#define MAX_STATE 64
#if MAX_STATE < MAX_U
#error MAX_STATE must hold the largest command
#endif

/* Robots one thread integrates together: their stages run as loops over the block, so the processor overlaps
 * independent robots instead of waiting on one robot's chain of dependent operations (as varipole/_jit.py's
 * BLOCK). Each robot's arithmetic is its own whatever the block or the thread: the results do not depend on
 * the batch's size, its split into blocks or the number of threads. */
#define BLOCK 32
/* Largest rotation within one stage taken by the angle-addition formulas (as varipole/_jit.py's SMALL_ANGLE). */
#define SMALL_ANGLE 0.1

/* (cos d, sin d) by their Taylor series, exact to round-off for |d| <= SMALL_ANGLE: varipole/_jit.py's _rotation,
 * operation for operation (Estrin's scheme). */
static inline void rotation(double d, double *c, double *s) {
    const double q = d * d, q2 = q * q;
    *s = d * ((1.0 - q * (1.0 / 6.0)) + q2 * (((1.0 / 120.0) - q * (1.0 / 5040.0)) +
                                            q2 * ((1.0 / 362880.0) - q * (1.0 / 39916800.0))));
    *c = (1.0 - q * 0.5) + q2 * (((1.0 / 24.0) - q * (1.0 / 720.0)) + q2 * ((1.0 / 40320.0) - q * (1.0 / 3628800.0)));
}

/* One RK4 job: n steps of the robots of s (batch x ns, updated in place), every stride-th state into out
 * (n / stride x batch x ns); its blocks of BLOCK robots are the items of a work_queue. */
typedef struct {
    const law_entry *law;
    const plant_entry *plant;
    int law_index, plant_index;
    const double *pc, *pp, *ref;
    Py_ssize_t n_ref, batch, n, stride;
    int ns;
    double h;
    double *s, *out;
} rk4_job;

/* n RK4 steps of the robots lo .. lo + m - 1, in the order of varipole/_jit.py's _rk4_batch: the heading's
 * cosine and sine once a step, the inner stages rotating them by their own heading increment (angle addition,
 * within an ulp of cos and sin; a stage turning more than SMALL_ANGLE calls them). Returns the first step after
 * which a sampled state of these robots was not finite, or -1; robots that turn non-finite are integrated on
 * (their NaN stays theirs). Inlined with a constant law and plant (rk4_pair), their code joins the loops over
 * the block and the compiler vectorises them (no fused multiply-add: the same bits as one robot at a time). */
static inline __attribute__((always_inline)) Py_ssize_t rk4_block_of(const rk4_job *job, Py_ssize_t lo, int m,
                                                                    const law_entry *law, const plant_entry *plant) {
    const int ny = plant->n_dy, ns = plant->n_dy + law->n_cd;
    const double h = job->h, h6 = h / 6.0;
    static const double weights[4] = {0.0, 0.5, 0.5, 1.0};
    /* Robot b's state entry j at x[j * BLOCK + b] (and its slopes alike): the loops over the block's
     * robots read and write memory in order. */
    double x[MAX_STATE * BLOCK], k[5][MAX_STATE * BLOCK], cs[2][BLOCK], c0[BLOCK], s0[BLOCK];
    Py_ssize_t bad = -1;
    for (int b = 0; b < m; b++)
        for (int j = 0; j < ns; j++)
            x[j * BLOCK + b] = job->s[(lo + b) * ns + j], k[0][j * BLOCK + b] = 0.0;
    for (Py_ssize_t i = 0; i < job->n; i++) {
        for (int b = 0; b < m; b++) c0[b] = cos(x[HEADING * BLOCK + b]), s0[b] = sin(x[HEADING * BLOCK + b]);
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC unroll 4 /* the stages' slopes then stay in registers (one robot) */
#endif
        for (int stage = 0; stage < 4; stage++) {
            const double *r = job->ref + (2 * i + (stage + 1) / 2) * job->n_ref;
            const double w = weights[stage] * h;
            const double *kp = k[stage];
            double *kn = k[stage + 1];
            int turns = 0;
            for (int b = 0; b < m; b++) {
                const double d = w * kp[HEADING * BLOCK + b];
                double dc, ds;
                rotation(d, &dc, &ds);
                cs[0][b] = c0[b] * dc - s0[b] * ds;
                cs[1][b] = s0[b] * dc + c0[b] * ds;
                turns |= !(fabs(d) <= SMALL_ANGLE);
            }
            if (turns) { /* a fast turn or a long step */
                for (int b = 0; b < m; b++) {
                    const double d = w * kp[HEADING * BLOCK + b];
                    if (!(fabs(d) <= SMALL_ANGLE)) {
                        cs[0][b] = cos(x[HEADING * BLOCK + b] + d);
                        cs[1][b] = sin(x[HEADING * BLOCK + b] + d);
                    }
                }
            }
            for (int b = 0; b < m; b++) {
                double st[MAX_STATE], dx[MAX_STATE], u[MAX_U];
                for (int j = 0; j < ns; j++) st[j] = x[j * BLOCK + b] + w * kp[j * BLOCK + b];
                law->f(job->pc, r, st, st + ny, cs[0][b], cs[1][b], u, dx + ny);
                plant->f(job->pp, st, u, cs[0][b], cs[1][b], dx);
                for (int j = 0; j < ns; j++) kn[j * BLOCK + b] = dx[j];
            }
        }
        for (int j = 0; j < ns; j++)
            for (int b = 0; b < m; b++) {
                const int q = j * BLOCK + b;
                x[q] += h6 * (k[1][q] + 2.0 * (k[2][q] + k[3][q]) + k[4][q]);
            }
        if ((i + 1) % job->stride == 0) {
            double *rows = job->out + ((i + 1) / job->stride - 1) * job->batch * ns;
            for (int b = 0; b < m; b++) {
                int finite = 1;
                for (int j = 0; j < ns; j++) {
                    rows[(lo + b) * ns + j] = x[j * BLOCK + b];
                    finite &= isfinite(x[j * BLOCK + b]) != 0;
                }
                if (!finite && bad < 0) bad = i + 1;
            }
        }
    }
    for (int b = 0; b < m; b++)
        for (int j = 0; j < ns; j++) job->s[(lo + b) * ns + j] = x[j * BLOCK + b];
    return bad;
}

typedef Py_ssize_t (*block_fn)(const rk4_job *, Py_ssize_t, int);

/* Any pair, through the tables' function pointers. */
static Py_ssize_t rk4_block_any(const rk4_job *job, Py_ssize_t lo, int m) {
    return rk4_block_of(job, lo, m, job->law, job->plant);
}

/* The pair (li, pi) of the tables compiled with its law and plant inlined, when both exist and fit. */
static inline __attribute__((always_inline)) Py_ssize_t rk4_pair(const rk4_job *job, Py_ssize_t lo, int m, int li,
                                                                int pi) {
    if (li >= N_LAWS || pi >= N_PLANTS) return rk4_block_any(job, lo, m);
    const law_entry *law = &LAWS[li < N_LAWS ? li : 0];
    const plant_entry *plant = &PLANTS[pi < N_PLANTS ? pi : 0];
    if (law->n_y > plant->n_dy || plant->n_y > plant->n_dy || plant->n_u > law->n_u || law->n_c > law->n_cd ||
        plant->n_dy + law->n_cd > MAX_STATE || plant->n_dy <= HEADING)
        return rk4_block_any(job, lo, m);
    if (m == 1) /* one robot (a single run): its loops over the block disappear */
        return rk4_block_of(job, lo, 1, law, plant);
    return rk4_block_of(job, lo, m, law, plant);
}

/* The pairs' loops twice where the compiler can choose at load time (GCC, x86-64 Linux): with AVX2 (four robots
 * per instruction) and without. Both give the same bits: no fused multiply-add either way (-ffp-contract=off,
 * and "avx2" does not enable FMA), and cos and sin stay the C library's. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define WIDE __attribute__((target_clones("avx2", "default")))
#else
#define WIDE
#endif

#define PAIR(li, pi) \
    static WIDE __attribute__((flatten)) Py_ssize_t rk4_pair_##li##_##pi(const rk4_job *job, Py_ssize_t lo, int m) { \
        return rk4_pair(job, lo, m, li, pi);                                                                 \
    }
#define PAIRS(li) PAIR(li, 0) PAIR(li, 1) PAIR(li, 2) PAIR(li, 3) PAIR(li, 4) PAIR(li, 5)
PAIRS(0) PAIRS(1) PAIRS(2) PAIRS(3) PAIRS(4) PAIRS(5) PAIRS(6) PAIRS(7) PAIRS(8) PAIRS(9) PAIRS(10) PAIRS(11)
#define ROW(li) {rk4_pair_##li##_0, rk4_pair_##li##_1, rk4_pair_##li##_2, rk4_pair_##li##_3, rk4_pair_##li##_4, \
                 rk4_pair_##li##_5}
/* Laws and plants beyond these run through rk4_block_any (correct, slower). */
#define INLINED_LAWS 12
#define INLINED_PLANTS 6
static const block_fn PAIR_BLOCKS[INLINED_LAWS][INLINED_PLANTS] = {ROW(0), ROW(1), ROW(2), ROW(3), ROW(4), ROW(5),
                                                                 ROW(6), ROW(7), ROW(8), ROW(9), ROW(10), ROW(11)};

/* A thread's share of a job: blocks until none is left; the first bad step it saw (or -1). */
/* Work split in items (blocks of robots, of samples) that threads take in turn; each item's result is its
 * own, so the results do not depend on which thread ran which item. */
typedef struct {
    Py_ssize_t (*run)(void *ctx, Py_ssize_t item); /* an item's first bad step, or -1 */
    void *ctx;
    Py_ssize_t items;
    Py_ssize_t next; /* taken with __atomic_fetch_add */
} work_queue;

/* A thread's share: items until none is left; the smallest bad step they returned (or -1). */
static Py_ssize_t drain(work_queue *q) {
    Py_ssize_t bad = -1;
    for (;;) {
        const Py_ssize_t item = __atomic_fetch_add(&q->next, 1, __ATOMIC_RELAXED);
        if (item >= q->items) return bad;
        const Py_ssize_t got = q->run(q->ctx, item);
        if (got >= 0 && (bad < 0 || got < bad)) bad = got;
    }
}

typedef struct {
    work_queue *queue;
    Py_ssize_t bad;
} worker;

static void *worker_main(void *arg) {
    worker *w = (worker *)arg;
    w->bad = drain(w->queue);
    return NULL;
}

/* Most threads one call starts. */
#define MAX_THREADS 64

/* The queue's items on `threads` threads (this one among them); the smallest bad step, or -1. A thread that
 * cannot start leaves its share to the others. */
static Py_ssize_t run_threads(work_queue *q, int threads) {
    pthread_t ids[MAX_THREADS];
    worker extra[MAX_THREADS];
    int started = 0;
    if (threads > q->items) threads = (int)q->items;
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    q->next = 0;
    for (int t = 1; t < threads; t++) {
        extra[started].queue = q;
        extra[started].bad = -1;
        if (pthread_create(&ids[started], NULL, worker_main, &extra[started]) != 0) break;
        started++;
    }
    Py_ssize_t bad = drain(q);
    for (int t = 0; t < started; t++) {
        pthread_join(ids[t], NULL);
        if (extra[t].bad >= 0 && (bad < 0 || extra[t].bad < bad)) bad = extra[t].bad;
    }
    return bad;
}

/* A block of robots of an RK4 job, with the job's pair inlined when it can be. */
static Py_ssize_t rk4_item(void *ctx, Py_ssize_t item) {
    const rk4_job *job = (const rk4_job *)ctx;
    const block_fn block = job->law_index < INLINED_LAWS && job->plant_index < INLINED_PLANTS
                               ? PAIR_BLOCKS[job->law_index][job->plant_index]
                               : rk4_block_any;
    const Py_ssize_t lo = item * BLOCK;
    return block(job, lo, (int)(job->batch - lo < BLOCK ? job->batch - lo : BLOCK));
}

/* The job on `threads` threads; the first step after which a sampled state was not finite, or -1. */
static Py_ssize_t rk4_loop(rk4_job *job, int threads) {
    work_queue q = {rk4_item, job, (job->batch + BLOCK - 1) / BLOCK, 0};
    return run_threads(&q, threads);
}

/* The data of a 1-D or n-D C-contiguous float64 array (writable if asked), its size in *count; NULL and a
 * TypeError naming the argument otherwise. The array stays owned by the caller. */
static double *get_doubles(PyObject *obj, Py_ssize_t *count, int writable, const char *what) {
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s: must be a numpy array; got %s", what, Py_TYPE(obj)->tp_name);
        return NULL;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_DOUBLE || !PyArray_IS_C_CONTIGUOUS(a) || (writable && !PyArray_ISWRITEABLE(a))) {
        PyErr_Format(PyExc_TypeError, "%s: must be a C-contiguous%s float64 array", what, writable ? " writable" : "");
        return NULL;
    }
    *count = PyArray_SIZE(a);
    return (double *)PyArray_DATA(a);
}

static PyObject *bad_size(const char *what, Py_ssize_t need, Py_ssize_t got) {
    PyErr_Format(PyExc_ValueError, "%s: needs %zd float64 values; got %zd", what, need, got);
    return NULL;
}

static int entry_index(PyObject *obj, int count, const char *what) {
    long i = PyLong_AsLong(obj);
    if (i == -1 && PyErr_Occurred()) return -1;
    if (i < 0 || i >= count) {
        PyErr_Format(PyExc_ValueError, "%s: no entry %ld", what, i);
        return -1;
    }
    return (int)i;
}

/* An RK4 job's arrays fetched and checked, the law against the plant and every array's size, in the order both
 * entry points (rk4, rk4_flat) report them; ref_o NULL: no reference array (rk4_flat makes its own). Everything
 * of *job is set; 0 with the exception set otherwise. `name` prefixes the message of a pair that does not fit. */
static int rk4_job_of(const char *name, int li, int pi, PyObject *pc_o, PyObject *pp_o, PyObject *ref_o,
                      Py_ssize_t n_ref, PyObject *s_o, PyObject *out_o, double h, Py_ssize_t n, Py_ssize_t stride,
                      rk4_job *job) {
    const law_entry *law = &LAWS[li];
    const plant_entry *plant = &PLANTS[pi];
    Py_ssize_t n_pc, n_pp, n_rf = 0, n_s, n_out;
    const double *pc = get_doubles(pc_o, &n_pc, 0, "pc"), *pp = pc ? get_doubles(pp_o, &n_pp, 0, "pp") : NULL;
    const double *ref = pp && ref_o ? get_doubles(ref_o, &n_rf, 0, "ref") : NULL;
    double *s = pp && (ref || !ref_o) ? get_doubles(s_o, &n_s, 1, "s") : NULL;
    double *out = s ? get_doubles(out_o, &n_out, 1, "out") : NULL;
    if (out == NULL) return 0;
    const int ny = plant->n_dy;
    const int ns = ny + law->n_cd;
    Py_ssize_t batch = ns > 0 ? n_s / ns : 0;
    if (ns > MAX_STATE || ny < plant->n_y || ny < law->n_y || ny <= HEADING || law->n_c > law->n_cd ||
        plant->n_u > law->n_u) {
        PyErr_Format(PyExc_ValueError, "%s: %s does not fit %s", name, law->name, plant->name);
        return 0;
    }
    if (n_s != batch * ns || batch == 0) {
        PyErr_Format(PyExc_ValueError, "s: needs a positive multiple of %d float64 values; got %zd", ns, n_s);
        return 0;
    }
    if (n_pc < law->n_p) return bad_size("pc", law->n_p, n_pc) != NULL;
    if (n_pp < plant->n_p) return bad_size("pp", plant->n_p, n_pp) != NULL;
    if (ref_o && n_rf < (2 * n + 1) * n_ref) return bad_size("ref", (2 * n + 1) * n_ref, n_rf) != NULL;
    if (n_out < (n / stride) * batch * ns) return bad_size("out", (n / stride) * batch * ns, n_out) != NULL;
    *job = (rk4_job){law, plant, li, pi, pc, pp, ref, n_ref, batch, n, stride, ns, h, s, out};
    return 1;
}

/* rk4(law, plant, pc, pp, ref, s, h, n, stride, out, n_ref[, threads]) -> first bad step or -1 */
static PyObject *py_rk4(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 11 && nargs != 12) {
        PyErr_SetString(PyExc_TypeError, "rk4 takes 11 or 12 arguments");
        return NULL;
    }
    int li = entry_index(args[0], N_LAWS, "law"), pi = li < 0 ? -1 : entry_index(args[1], N_PLANTS, "plant");
    if (pi < 0) return NULL;
    const law_entry *law = &LAWS[li];
    double h = PyFloat_AsDouble(args[6]);
    Py_ssize_t n = PyLong_AsSsize_t(args[7]), stride = PyLong_AsSsize_t(args[8]), n_ref = PyLong_AsSsize_t(args[10]);
    long threads = nargs == 12 ? PyLong_AsLong(args[11]) : 1;
    if (PyErr_Occurred()) return NULL;
    if (threads < 1) {
        PyErr_SetString(PyExc_ValueError, "rk4: threads must be at least 1");
        return NULL;
    }
    if (n < 0 || stride < 1 || n % stride != 0 || n_ref < law->n_r) {
        PyErr_SetString(PyExc_ValueError, "rk4: needs n >= 0, stride >= 1 dividing n, n_ref >= the law's reference");
        return NULL;
    }
    rk4_job job;
    if (!rk4_job_of("rk4", li, pi, args[2], args[3], args[4], n_ref, args[5], args[9], h, n, stride, &job)) return NULL;
    Py_ssize_t bad;
    Py_BEGIN_ALLOW_THREADS
    bad = rk4_loop(&job, (int)(threads < MAX_THREADS ? threads : MAX_THREADS));
    Py_END_ALLOW_THREADS
    return PyLong_FromSsize_t(bad);
}

/* The law's commands at sampled states (py_commands): blocks of COMMAND_ROWS sample rows are the items. */
typedef struct {
    const law_entry *law;
    const double *pc, *ref, *s;
    double *u, *cd; /* cd: the rates too (NULL: not) */
    Py_ssize_t n_ref, ny, ns, rows, batch;
} commands_job;

#define COMMAND_ROWS 16

/* The commands (and rates) of the sample rows first .. last - 1 of a commands_job. */
static WIDE void commands_rows(const commands_job *job, Py_ssize_t first, Py_ssize_t last) {
    const law_entry *law = job->law;
    double cd[MAX_STATE];
    for (Py_ssize_t t = first; t < last; t++) {
        for (Py_ssize_t b = 0; b < job->batch; b++) {
            const double *x = job->s + (t * job->batch + b) * job->ns;
            law->f(job->pc, job->ref + t * job->n_ref, x, x + job->ny, cos(x[HEADING]), sin(x[HEADING]),
                   job->u + (t * job->batch + b) * law->n_u, cd);
            if (job->cd != NULL)
                for (int j = 0; j < law->n_cd; j++) job->cd[(t * job->batch + b) * law->n_cd + j] = cd[j];
        }
    }
}

static Py_ssize_t commands_item(void *ctx, Py_ssize_t item) {
    const commands_job *job = (const commands_job *)ctx;
    const Py_ssize_t first = item * COMMAND_ROWS;
    commands_rows(job, first, first + COMMAND_ROWS < job->rows ? first + COMMAND_ROWS : job->rows);
    return -1;
}

/* commands(law, pc, ref, s, u, n_ref, ny[, threads[, cd]]) -> None: u[t, b] = the law's command at the state s[t, b]
 * (its ny plant entries, then the law's) with the reference row ref[t], the heading's cosine and sine from cos
 * and sin; ref (T, n_ref), s (T, B, ns) and u (T, B, n_u) C-contiguous float64; cd (T, B, n_cd), if given and
 * not None, the law's rates c' there. What the RK4 loop's first stage computes at a step's start. */
static PyObject *py_commands(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs < 7 || nargs > 9) {
        PyErr_SetString(PyExc_TypeError, "commands takes 7 to 9 arguments");
        return NULL;
    }
    int li = entry_index(args[0], N_LAWS, "law");
    if (li < 0) return NULL;
    const law_entry *law = &LAWS[li];
    Py_ssize_t n_ref = PyLong_AsSsize_t(args[5]), ny = PyLong_AsSsize_t(args[6]);
    long threads = nargs >= 8 ? PyLong_AsLong(args[7]) : 1;
    if (PyErr_Occurred()) return NULL;
    if (threads < 1) {
        PyErr_SetString(PyExc_ValueError, "commands: threads must be at least 1");
        return NULL;
    }
    Py_ssize_t n_pc, n_rf, n_s, n_u;
    const double *pc = get_doubles(args[1], &n_pc, 0, "pc"), *ref = pc ? get_doubles(args[2], &n_rf, 0, "ref") : NULL;
    const double *s = ref ? get_doubles(args[3], &n_s, 0, "s") : NULL;
    double *u = s ? get_doubles(args[4], &n_u, 1, "u") : NULL;
    if (u == NULL) return NULL;
    const Py_ssize_t ns = ny + law->n_cd;
    if (n_ref < 1 || n_ref < law->n_r || ny < law->n_y || ny <= HEADING || ns > MAX_STATE) {
        PyErr_Format(PyExc_ValueError, "commands: %s cannot take a reference row of %zd and %zd plant states", law->name,
                     n_ref, ny);
        return NULL;
    }
    if (n_pc < law->n_p) return bad_size("pc", law->n_p, n_pc);
    const Py_ssize_t rows = n_rf / n_ref, count = n_s / ns, batch = rows ? count / rows : 0;
    if (rows * n_ref != n_rf) return bad_size("ref", (rows + 1) * n_ref, n_rf);
    if (count * ns != n_s || batch * rows != count) {
        PyErr_Format(PyExc_ValueError, "s: needs a multiple of %zd float64 values (%zd sample rows of %zd); got %zd",
                     rows * ns, rows, ns, n_s);
        return NULL;
    }
    if (n_u != count * law->n_u) return bad_size("u", count * law->n_u, n_u);
    Py_ssize_t n_cd = 0;
    double *cd = nargs == 9 && args[8] != Py_None ? get_doubles(args[8], &n_cd, 1, "cd") : NULL;
    if (cd == NULL && PyErr_Occurred()) return NULL;
    if (cd != NULL && n_cd != count * law->n_cd) return bad_size("cd", count * law->n_cd, n_cd);
    commands_job job = {law, pc, ref, s, u, cd, n_ref, ny, ns, rows, batch};
    work_queue q = {commands_item, &job, (rows + COMMAND_ROWS - 1) / COMMAND_ROWS, 0};
    Py_BEGIN_ALLOW_THREADS
    run_threads(&q, (int)(threads < MAX_THREADS ? threads : MAX_THREADS));
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* The law of one robot for given sizes and parameters: u + c' as one tuple of floats (heading from y). */
static PyObject *call_law(const law_entry *law, Py_ssize_t n_r, Py_ssize_t n_y, Py_ssize_t n_c, const double *p,
                          PyObject *const *args) {
    Py_ssize_t nr_, ny_, nc_;
    const double *r = get_doubles(args[0], &nr_, 0, "r");
    const double *y = r ? get_doubles(args[1], &ny_, 0, "y") : NULL, *c = y ? get_doubles(args[2], &nc_, 0, "c") : NULL;
    if (c == NULL) return NULL;
    if (nr_ != n_r || ny_ != n_y || nc_ != n_c) {
        const char *name = strrchr(law->name, '.');
        PyErr_Format(PyExc_ValueError,
                     "the compiled %s takes a reference row, a plant state and an internal state of sizes %zd, %zd "
                     "and %zd; got %zd, %zd and %zd", name ? name + 1 : law->name, n_r, n_y, n_c, nr_, ny_, nc_);
        return NULL;
    }
    double u[MAX_U + MAX_STATE];
    law->f(p, r, y, c, cos(y[HEADING]), sin(y[HEADING]), u, u + law->n_u);
    PyObject *result = PyTuple_New(law->n_u + law->n_cd);
    for (int j = 0; result != NULL && j < law->n_u + law->n_cd; j++) {
        PyObject *v = PyFloat_FromDouble(u[j]);
        if (v == NULL) {
            Py_CLEAR(result);
            break;
        }
        PyTuple_SET_ITEM(result, j, v);
    }
    return result;
}

/* A compiled law bound to its sizes and parameters: called as f(r, y, c) through vectorcall. */
typedef struct {
    PyObject_HEAD
    vectorcallfunc vectorcall;
    const law_entry *law;
    Py_ssize_t n_r, n_y, n_c;
    PyObject *params; /* a C-contiguous float64 array, owned */
    const double *p;
} BoundLaw;

static PyObject *bound_law_call(PyObject *self, PyObject *const *args, size_t nargsf, PyObject *kwnames) {
    BoundLaw *b = (BoundLaw *)self;
    if (PyVectorcall_NARGS(nargsf) != 3 || (kwnames != NULL && PyTuple_GET_SIZE(kwnames) != 0)) {
        PyErr_SetString(PyExc_TypeError, "a compiled law takes three positional arguments: (r, y, c)");
        return NULL;
    }
    return call_law(b->law, b->n_r, b->n_y, b->n_c, b->p, args);
}

static void bound_law_dealloc(PyObject *self) {
    Py_XDECREF(((BoundLaw *)self)->params);
    Py_TYPE(self)->tp_free(self);
}

static PyObject *bound_law_repr(PyObject *self) {
    BoundLaw *b = (BoundLaw *)self;
    return PyUnicode_FromFormat("<compiled law %s (C) of sizes %zd, %zd, %zd>", b->law->name, b->n_r, b->n_y, b->n_c);
}

static PyTypeObject BoundLawType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "varipole._ckernels.BoundLaw",
    .tp_basicsize = sizeof(BoundLaw),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_vectorcall_offset = offsetof(BoundLaw, vectorcall),
    .tp_call = PyVectorcall_Call,
    .tp_dealloc = bound_law_dealloc,
    .tp_repr = bound_law_repr,
    .tp_doc = "f(r, y, c) -> u + c': a compiled law bound to its sizes and parameters",
};

/* bind(law, n_r, n_y, n_c, p) -> f(r, y, c); r, y and c must then have exactly n_r, n_y and n_c entries. */
static PyObject *py_bind(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "bind takes 5 arguments");
        return NULL;
    }
    int li = entry_index(args[0], N_LAWS, "law");
    if (li < 0) return NULL;
    const law_entry *law = &LAWS[li];
    Py_ssize_t n_r = PyLong_AsSsize_t(args[1]), n_y = PyLong_AsSsize_t(args[2]), n_c = PyLong_AsSsize_t(args[3]);
    if (PyErr_Occurred()) return NULL;
    if (n_r < law->n_r || n_y < law->n_y || n_y <= HEADING || n_c != law->n_cd) {
        PyErr_Format(PyExc_ValueError, "bind: %s cannot take sizes %zd, %zd and %zd", law->name, n_r, n_y, n_c);
        return NULL;
    }
    Py_ssize_t np_;
    const double *p = get_doubles(args[4], &np_, 0, "p");
    if (p == NULL) return NULL;
    if (np_ < law->n_p) return bad_size("p", law->n_p, np_);
    BoundLaw *b = PyObject_New(BoundLaw, &BoundLawType);
    if (b == NULL) return NULL;
    b->vectorcall = bound_law_call;
    b->law = law;
    b->n_r = n_r, b->n_y = n_y, b->n_c = n_c;
    Py_INCREF(args[4]);
    b->params = args[4];
    b->p = p;
    return (PyObject *)b;
}

/* Largest order of the compiled synthesis (larger ones stay on numpy). */
#define MAX_ORDER 16

/* Where a synthesis of order n reads its points and writes their gains: rho[p, k, i] (the i-th derivative of the
 * k-th PD-eigenvalue at point p; entry e = k n + i) is re[e][p * re_step[e]] + i im[e][p * im_step[e]]; point p's
 * gains (-x) go to gain[p * gain_step + j] and their imaginary parts to gain_i[p * gain_step + j] (gain_i NULL:
 * not kept). py_synthesis's arrays, or the expression tapes' slots and the rows of a reference (ref_rows), with no
 * copy between. */
typedef struct {
    const double *re[MAX_ORDER * MAX_ORDER], *im[MAX_ORDER * MAX_ORDER];
    Py_ssize_t re_step[MAX_ORDER * MAX_ORDER], im_step[MAX_ORDER * MAX_ORDER], gain_step;
    double *gain, *gain_i;
    double *lanes; /* SYNTHESIS_TABLES(n) zeros, the synthesis's tables kept from one call to the next; NULL: its own */
} synthesis_io;

/* Doubles of the tables of a synthesis of order n (synthesis_points). */
#define SYNTHESIS_TABLES(n) ((size_t)(2 * (n) * ((n) + 1) * ((n) + 1) + 2 * (n)) * SYNTHESIS_LANES)

/* The lanes of points p0 .. p0 + m - 1 (and past them, point p0 again) of an entry at src, step doubles apart;
 * the usual steps (a real tape's slots, a complex one's, a constant zero) with loads the compiler vectorises
 * (omp simd: lanes and src never overlap, which GCC cannot tell; without it, one double at a time). */
static inline __attribute__((always_inline)) void lanes_of(double *lanes, const double *src, Py_ssize_t step,
                                                           npy_intp p0, int m) {
    enum { L = SYNTHESIS_LANES };
    if (m == L && step == 1)
        _Pragma("omp simd") for (int q = 0; q < L; q++) lanes[q] = src[p0 + q];
    else if (m == L && step == 2)
        _Pragma("omp simd") for (int q = 0; q < L; q++) lanes[q] = src[2 * (p0 + q)];
    else if (step == 0)
        _Pragma("omp simd") for (int q = 0; q < L; q++) lanes[q] = src[0];
    else
        _Pragma("omp simd") for (int q = 0; q < L; q++) lanes[q] = src[(p0 + (q < m ? q : 0)) * step];
}

/* The synthesis of `count` points of order n (see py_synthesis), SYNTHESIS_LANES at a time: tr_ and ti_ hold the
 * points of a block side by side (entry [k, l, j] of lane q at ((k * (n + 1) + l) * (n + 1) + j) * LANES + q), so
 * that each of the translated synthesis's operations is one loop over the lanes, which the compiler vectorises;
 * each lane's arithmetic is the scalar synthesis's (the same bits). The lanes past the last point repeat the
 * block's first point. Returns -1 if the tables could not be allocated. */
static inline __attribute__((always_inline)) int synthesis_points(const synthesis_io *io, unsigned char *flags,
                                                                  npy_intp count, const long n) {
    enum { L = SYNTHESIS_LANES };
    const long n1 = n + 1, size = n * n1 * n1 * L;
    double *tr_ = io->lanes != NULL ? io->lanes : calloc(SYNTHESIS_TABLES(n), sizeof(double));
    if (tr_ == NULL) return -1; /* the tables' entries this does not write (P_0's derivatives) stay 0 */
    double *ti_ = tr_ + size, *xr_ = ti_ + size, *xi_ = xr_ + n * L;
    arr tr = {tr_, {n, n1, n1}, {n1 * n1 * L, n1 * L, L}}, ti = {ti_, {n, n1, n1}, {n1 * n1 * L, n1 * L, L}};
    arr ar = {tr_, {n, n1, 0}, {n1 * n1 * L, L, 0}}, ai = {ti_, {n, n1, 0}, {n1 * n1 * L, L, 0}}; /* tr[:, 0] */
    arr xr = {xr_, {n, 0, 0}, {L, 0, 0}}, xi = {xi_, {n, 0, 0}, {L, 0, 0}};
    long ok[L], bad[L];
    for (npy_intp p0 = 0; p0 < count; p0 += L) {
        const int m = count - p0 < L ? (int)(count - p0) : L;
        for (long k = 0; k < n; k++)
            for (long i = 0; i < n; i++) {
                const long e = k * n + i;
                double *re = tr_ + ((k * n1 + i) * n1 + 1) * L, *im = ti_ + ((k * n1 + i) * n1 + 1) * L;
                if (m == L && io->re_step[e] == 2 && io->im_step[e] == 2 && io->im[e] == io->re[e] + 1) {
                    const double *src = io->re[e] + 2 * p0; /* a complex tape's (re, im) pairs: split in one pass */
                    _Pragma("omp simd") for (int q = 0; q < L; q++) re[q] = src[2 * q], im[q] = src[2 * q + 1];
                    continue;
                }
                lanes_of(re, io->re[e], io->re_step[e], p0, m);
                lanes_of(im, io->im[e], io->im_step[e], p0, m);
            }
        synthesise_lanes(tr, ti, ar, ai, xr, xi, ok, bad);
        for (int q = 0; q < m; q++) {
            double *g = io->gain + (p0 + q) * io->gain_step;
            for (long j = 0; j < n; j++) g[j] = -xr_[j * L + q];
            if (io->gain_i != NULL) {
                double *gi = io->gain_i + (p0 + q) * io->gain_step;
                for (long j = 0; j < n; j++) gi[j] = -xi_[j * L + q];
            }
            flags[p0 + q] = (unsigned char)((ok[q] ? 0 : SYNTHESIS_SINGULAR) | (bad[q] ? SYNTHESIS_COMPLEX : 0));
        }
    }
    if (tr_ != io->lanes) free(tr_);
    return 0;
}

/* synthesis_points with the order a constant for the usual orders (the compiler unrolls the synthesis's loops),
 * twice where the compiler can choose at load time: with AVX2 (four lanes per instruction) and without. */
static WIDE int synthesis_run(const synthesis_io *io, unsigned char *flags, npy_intp count, long n) {
    switch (n) {
    case 2: return synthesis_points(io, flags, count, 2);
    case 3: return synthesis_points(io, flags, count, 3);
    case 4: return synthesis_points(io, flags, count, 4);
    default: return synthesis_points(io, flags, count, n);
    }
}

/* synthesis(rho, alpha_r, alpha_i, flags): the gains at every point, as varipole._jit's _synthesis_loop.
 * rho (N, n, n) complex128 with rho[p, k, i] the i-th derivative of the k-th PD-eigenvalue; alpha_r and
 * alpha_i (N, n) float64 receive -x (the gains); flags (N,) uint8 the SINGULAR (1) and COMPLEX (2) bits. */
static PyObject *py_synthesis(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "synthesis takes 4 arguments");
        return NULL;
    }
    for (int a = 0; a < 4; a++) {
        if (!PyArray_Check(args[a]) || !PyArray_IS_C_CONTIGUOUS((PyArrayObject *)args[a])) {
            PyErr_Format(PyExc_TypeError, "synthesis: argument %d must be a C-contiguous numpy array", a);
            return NULL;
        }
    }
    PyArrayObject *rho = (PyArrayObject *)args[0], *ar_ = (PyArrayObject *)args[1], *ai_ = (PyArrayObject *)args[2],
                  *fl = (PyArrayObject *)args[3];
    if (PyArray_TYPE(rho) != NPY_CDOUBLE || PyArray_NDIM(rho) != 3 || PyArray_TYPE(ar_) != NPY_DOUBLE ||
        PyArray_TYPE(ai_) != NPY_DOUBLE || PyArray_TYPE(fl) != NPY_UINT8 || !PyArray_ISWRITEABLE(ar_) ||
        !PyArray_ISWRITEABLE(ai_) || !PyArray_ISWRITEABLE(fl)) {
        PyErr_SetString(PyExc_TypeError, "synthesis: needs rho complex128 (N, n, n), writable float64 alphas, uint8 flags");
        return NULL;
    }
    const npy_intp count = PyArray_DIM(rho, 0), n = PyArray_DIM(rho, 1);
    if (PyArray_DIM(rho, 2) != n || n < 1 || n > MAX_ORDER || PyArray_SIZE(ar_) != count * n ||
        PyArray_SIZE(ai_) != count * n || PyArray_SIZE(fl) != count) {
        PyErr_Format(PyExc_ValueError, "synthesis: needs rho (N, n, n) with 1 <= n <= %d, alphas (N, n), flags (N,)",
                     MAX_ORDER);
        return NULL;
    }
    const double *z = (const double *)PyArray_DATA(rho);
    synthesis_io io = {.gain = PyArray_DATA(ar_), .gain_i = PyArray_DATA(ai_), .gain_step = n};
    for (npy_intp e = 0; e < n * n; e++) /* rho's entries side by side, real and imaginary parts */
        io.re[e] = z + 2 * e, io.im[e] = z + 2 * e + 1, io.re_step[e] = io.im_step[e] = 2 * n * n;
    unsigned char *flags = PyArray_DATA(fl);
    int status;
    Py_BEGIN_ALLOW_THREADS
    status = synthesis_run(&io, flags, count, (long)n);
    Py_END_ALLOW_THREADS
    if (status < 0) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* --- the flatness laws' reference rows in one pass (flat_reference, rk4_flat) ---------------------------------- */

/* The expression tapes' interpreter, from varipole.expressions._ctape (its capsule VM), on first use. */
static const tape_vm *TAPE_VM = NULL;

/* One tape of a reference: its program, constants and block of slots, and where its roots go. */
typedef struct {
    const int64_t *code, *roots, *columns;
    const double *constants;
    Py_ssize_t n_code, nc, n_slots, n_roots;
    int width; /* 1 real, 2 complex */
    double *r; /* the block of slots */
} ref_tape;

/* The reference rows (N, c + 2 m) of a flatness law: the trajectory's tape (tapes[0]) into columns 0 .. c - 1,
 * then the gains of poles x (tapes[first_x .. first_y - 1]) and of poles y (tapes[first_y .. count - 1]; none: x's
 * gains again), with the work space of one block. */
typedef struct {
    ref_tape tapes[5];
    int count, first_x, first_y, fused;
    long m;
    Py_ssize_t width, c;
    double *work, *lanes, *block_rows; /* lanes: the synthesis's tables (synthesis_io); block_rows: a block's rows */
    unsigned char *flags;
} ref_plan;

static PyArrayObject *typed(PyObject *obj, int type, int ndim) {
    if (!PyArray_Check(obj)) return NULL;
    PyArrayObject *a = (PyArrayObject *)obj;
    return PyArray_TYPE(a) == type && PyArray_NDIM(a) == ndim && PyArray_IS_C_CONTIGUOUS(a) ? a : NULL;
}

/* A tape from (code (n, 5) int64, constants (k,) float64 or complex128, n_slots, roots (r,) int64, columns (r,)
 * int64), its columns below `n_columns`; 0 with a TypeError or ValueError naming `what` otherwise. */
static int ref_tape_of(PyObject *obj, Py_ssize_t n_columns, const char *what, ref_tape *tp) {
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != 5) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple (code, constants, n_slots, roots, columns)", what);
        return 0;
    }
    PyArrayObject *code = typed(PyTuple_GET_ITEM(obj, 0), NPY_INT64, 2);
    PyObject *k = PyTuple_GET_ITEM(obj, 1);
    PyArrayObject *constants = typed(k, NPY_DOUBLE, 1);
    tp->width = 1;
    if (constants == NULL && (constants = typed(k, NPY_CDOUBLE, 1)) != NULL) tp->width = 2;
    PyArrayObject *roots = typed(PyTuple_GET_ITEM(obj, 3), NPY_INT64, 1);
    PyArrayObject *columns = typed(PyTuple_GET_ITEM(obj, 4), NPY_INT64, 1);
    tp->n_slots = PyLong_AsSsize_t(PyTuple_GET_ITEM(obj, 2));
    if (tp->n_slots == -1 && PyErr_Occurred()) return 0;
    if (code == NULL || constants == NULL || roots == NULL || columns == NULL || PyArray_DIM(code, 1) != 5) {
        PyErr_Format(PyExc_TypeError, "%s needs code (n, 5) int64, constants float64 or complex128, roots and "
                                      "columns int64, all C-contiguous", what);
        return 0;
    }
    tp->code = PyArray_DATA(code), tp->n_code = PyArray_DIM(code, 0);
    tp->constants = PyArray_DATA(constants), tp->nc = PyArray_DIM(constants, 0);
    tp->roots = PyArray_DATA(roots), tp->columns = PyArray_DATA(columns), tp->n_roots = PyArray_DIM(roots, 0);
    tp->r = NULL;
    int ok = PyArray_DIM(columns, 0) == tp->n_roots && TAPE_VM->valid(tp->code, tp->n_code, tp->nc, tp->n_slots);
    for (Py_ssize_t j = 0; ok && j < tp->n_roots; j++)
        ok = tp->roots[j] >= 0 && tp->roots[j] < tp->n_slots && tp->columns[j] >= 0 && tp->columns[j] < n_columns;
    if (!ok) PyErr_Format(PyExc_ValueError, "%s has an instruction, a root or a column out of range", what);
    return ok;
}

/* The tapes of a tuple of one or two (a real and a complex one) into plan->tapes; 0 with an exception otherwise. */
static int ref_tapes_of(PyObject *obj, Py_ssize_t n_columns, const char *what, ref_plan *plan) {
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) < 1 || PyTuple_GET_SIZE(obj) > 2) {
        PyErr_Format(PyExc_TypeError, "%s must be a tuple of one or two tapes", what);
        return 0;
    }
    for (Py_ssize_t j = 0; j < PyTuple_GET_SIZE(obj); j++)
        if (!ref_tape_of(PyTuple_GET_ITEM(obj, j), n_columns, what, &plan->tapes[plan->count++])) return 0;
    return 1;
}

/* A work space of the plan's own (a copy of a plan gets another one), its constants in place; 0 with a
 * MemoryError otherwise. */
static int ref_plan_work(ref_plan *plan) {
    const int B = TAPE_VM->block;
    size_t doubles = SYNTHESIS_TABLES(plan->m) + (size_t)(B * plan->width);
    for (int j = 0; j < plan->count; j++) doubles += (size_t)(plan->tapes[j].n_slots * plan->tapes[j].width * B);
    if ((plan->work = malloc(doubles * sizeof(double) + (size_t)B)) == NULL) {
        PyErr_NoMemory();
        return 0;
    }
    plan->lanes = plan->work;
    memset(plan->lanes, 0, SYNTHESIS_TABLES(plan->m) * sizeof(double));
    plan->block_rows = plan->lanes + SYNTHESIS_TABLES(plan->m);
    double *next = plan->block_rows + B * plan->width;
    for (int j = 0; j < plan->count; j++) {
        ref_tape *tp = &plan->tapes[j];
        tp->r = next, next += tp->n_slots * tp->width * B;
        TAPE_VM->block_init(tp->r, tp->constants, tp->nc, tp->width);
    }
    plan->flags = (unsigned char *)next;
    return 1;
}

/* The plan of args = (trajectory, poles_x, poles_y, n_poles, fused) for rows of `width` columns, its work space
 * allocated and its constants in place; 0 with an exception otherwise (nothing to free). The tuples stay the
 * caller's, alive while the plan is used. */
static int ref_plan_of(PyObject *const *args, Py_ssize_t width, ref_plan *plan) {
    if (TAPE_VM == NULL && (TAPE_VM = (const tape_vm *)PyCapsule_Import(TAPE_VM_CAPSULE, 0)) == NULL) return 0;
    plan->m = PyLong_AsLong(args[3]);
    plan->fused = PyObject_IsTrue(args[4]);
    if ((plan->m == -1 && PyErr_Occurred()) || plan->fused < 0) return 0;
    if (plan->m < 1 || plan->m > MAX_ORDER || width < 2 * plan->m) {
        PyErr_Format(PyExc_ValueError, "reference: needs 1 <= n_poles <= %d and rows of c + 2 n_poles columns",
                     MAX_ORDER);
        return 0;
    }
    const long m = plan->m, mm = m * m;
    plan->width = width, plan->c = width - 2 * m, plan->count = 0;
    if (!ref_tape_of(args[0], plan->c, "trajectory", &plan->tapes[plan->count++])) return 0;
    if (plan->tapes[0].width != 1) {
        PyErr_SetString(PyExc_TypeError, "the trajectory's tape must be real");
        return 0;
    }
    plan->first_x = plan->count;
    if (!ref_tapes_of(args[1], mm, "poles_x", plan)) return 0;
    plan->first_y = plan->count;
    if (args[2] != Py_None && !ref_tapes_of(args[2], mm, "poles_y", plan)) return 0;
    return ref_plan_work(plan);
}

/* The tape on the first m times of its block (from t), its constants already in place. */
static void ref_tape_run(const ref_tape *tp, const double *t, int m, int fused) {
    if (tp->width == 1) {
        for (int i = 0; i < m; i++) tp->r[i] = t[i];
        TAPE_VM->run_real(tp->code, tp->n_code, tp->r, m, tp->nc);
    } else {
        for (int i = 0; i < m; i++) tp->r[2 * i] = t[i], tp->r[2 * i + 1] = 0.0; /* a complex tape reads t + 0i */
        TAPE_VM->run_complex(tp->code, tp->n_code, tp->r, m, fused);
    }
}

/* The plan's rows at the n times t; the number of points whose synthesis was flagged, or -1 (out of memory). */
static Py_ssize_t ref_rows(const ref_plan *plan, const double *t, Py_ssize_t n, double *rows) {
    static const double zero = 0.0; /* the imaginary part of a real tape's roots */
    const int B = TAPE_VM->block;
    const long m = plan->m;
    const Py_ssize_t width = plan->width, c = plan->c;
    Py_ssize_t flagged = 0;
    for (Py_ssize_t start = 0; start < n; start += B) {
        const int mb = (int)(n - start < B ? n - start : B);
        double *out = plan->block_rows; /* rows made in cache, then copied in order (whole lines, no scattered misses) */
        const ref_tape *traj = &plan->tapes[0];
        ref_tape_run(traj, t + start, mb, plan->fused);
        for (Py_ssize_t j = 0; j < traj->n_roots; j++) {
            const double *src = traj->r + traj->roots[j] * B;
            for (int i = 0; i < mb; i++) out[i * width + traj->columns[j]] = src[i];
        }
        for (int axis = 0; axis < 2; axis++) {
            const int lo = axis == 0 ? plan->first_x : plan->first_y, hi = axis == 0 ? plan->first_y : plan->count;
            const Py_ssize_t col = c + axis * m;
            if (lo == hi) { /* no poles y: the gains of x */
                for (int i = 0; i < mb; i++)
                    for (long j = 0; j < m; j++) out[i * width + col + j] = out[i * width + c + j];
                continue;
            }
            synthesis_io io = {.gain = out + col, .gain_step = width, .lanes = plan->lanes}; /* slots in, rows out */
            for (long e = 0; e < m * m; e++) io.re[e] = io.im[e] = &zero, io.re_step[e] = io.im_step[e] = 0;
            for (int q = lo; q < hi; q++) {
                const ref_tape *tp = &plan->tapes[q];
                ref_tape_run(tp, t + start, mb, plan->fused);
                for (Py_ssize_t j = 0; j < tp->n_roots; j++) {
                    const double *src = tp->r + tp->roots[j] * B * tp->width;
                    const Py_ssize_t e = tp->columns[j];
                    io.re[e] = src, io.re_step[e] = tp->width;
                    io.im[e] = tp->width == 1 ? &zero : src + 1, io.im_step[e] = tp->width == 1 ? 0 : 2;
                }
            }
            if (synthesis_run(&io, plan->flags, mb, m) < 0) return -1;
            for (int i = 0; i < mb; i++) flagged += plan->flags[i] != 0;
        }
        memcpy(rows + start * width, out, sizeof(double) * (size_t)(mb * width));
    }
    return flagged;
}

/* flat_reference(trajectory, poles_x, poles_y, n_poles, fused, t, rows) -> the number of points whose synthesis
 * was flagged (singular or complex gains; the caller then takes the path that names the error).
 *
 * The reference rows of the flatness laws (_FlatnessController.reference) at the times t (N,) into rows (N, c +
 * 2 n_poles) float64: columns 0 .. c - 1 the trajectory's tape (a 5-tuple, see ref_tape_of: a real tape whose
 * roots go to those columns), then the gains of poles_x and of poles_y (None: poles_x's again). Each poles is a
 * tuple of one or two tapes (a real and a complex one) whose roots give rho[k, i], the i-th derivative of the k-th
 * PD-eigenvalue, at column k * n_poles + i. The same operations as numpy's path (the tapes' and the synthesis's),
 * on blocks of the tape's times that stay in cache, without Python between; the GIL released. */
static PyObject *py_flat_reference(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "flat_reference takes 7 arguments");
        return NULL;
    }
    Py_ssize_t n;
    const double *t = get_doubles(args[5], &n, 0, "t");
    if (t == NULL) return NULL;
    PyArrayObject *rows = typed(args[6], NPY_DOUBLE, 2);
    if (PyArray_NDIM((PyArrayObject *)args[5]) != 1 || rows == NULL || !PyArray_ISWRITEABLE(rows) ||
        PyArray_DIM(rows, 0) != n) {
        PyErr_SetString(PyExc_ValueError, "flat_reference: needs t (N,) and writable C-contiguous float64 rows (N, c)");
        return NULL;
    }
    ref_plan plan;
    if (!ref_plan_of(args, PyArray_DIM(rows, 1), &plan)) return NULL;
    Py_ssize_t flagged;
    Py_BEGIN_ALLOW_THREADS
    flagged = ref_rows(&plan, t, n, PyArray_DATA(rows));
    Py_END_ALLOW_THREADS
    free(plan.work);
    return flagged < 0 ? PyErr_NoMemory() : PyLong_FromSsize_t(flagged);
}

/* Chunks of reference rows a run keeps ready ahead of its integration. */
#define RING 3
/* How long the integration waits for the producer to take the chunk it needs before making it itself (the
 * producer takes each as soon as it made the one before: one not taken after this is not running). */
#define STALLED_US 100

/* An RK4 run whose reference rows one thread computes (chunk after chunk, RING ahead) while another integrates. */
typedef struct {
    rk4_job job; /* s, ref, out and n set per chunk */
    const ref_plan *plan, *plan0; /* plan0: the calling thread's copy, for chunk 0 (its own work space) */
    double t0;
    Py_ssize_t steps, first, chunk, chunks;
    double *ring[RING];
    double *times, *times0; /* the (2 chunk + 1) stage times of the producer's chunks and of the calling thread's */
    int stop_on_bad, helper; /* helper: make the chunks after the first on a second thread */
    long lag_us;              /* the tests' slow producer: a pause before each of its chunks (0: none) */
    pthread_mutex_t mu;
    pthread_cond_t cv;
    Py_ssize_t claimed, made, consumed, flagged_chunk; /* claimed: the next chunk to make (by either thread);
                                                          flagged_chunk: the first flagged chunk, or chunks */
    Py_ssize_t in_slot[RING]; /* the chunk whose rows a ring buffer holds (-1: none yet) */
    int failed;   /* out of memory (producer) */
    int stopping; /* the consumer stopped early */
    const double *sample_t; /* the reference also at these n_samples times (NULL: none), into sample_rows */
    double *sample_rows;
    Py_ssize_t n_samples;
    unsigned char *sample_made; /* per sample time: its row copied from a chunk's (one thread writes each) */
    int samples_done; /* sample_rows written, none flagged */
    double *u, *cd;        /* the law's commands and rates at the samples (T, batch, n_u / n_cd; NULL: not made) */
    const double *s_init;  /* the state at the first sample (the rows out hold the others) */
    Py_ssize_t commands_made; /* the samples 0 .. commands_made - 1 whose commands the producer made */
    int commands_done;     /* u and cd written at every sample */
} pipeline;

/* The chunks grow by a quarter (in whole samples) from `first` steps until they reach `chunk`: each chunk's
 * reference, computed while the chunk before it is integrated, is then ready before that ends wherever the
 * reference takes less than 4/5 of the integration's time (doubling, the integration waited about 0.2 ms of a
 * paper-kinematic run). Chunk k's first step and its steps. */
static Py_ssize_t chunk_start(const pipeline *p, Py_ssize_t k) {
    Py_ssize_t start = 0, size = p->first;
    const Py_ssize_t stride = p->job.stride;
    for (; k > 0 && size < p->chunk; k--) start += size, size += (size / 4 + stride - 1) / stride * stride;
    return start + k * p->chunk;
}

static Py_ssize_t chunk_steps(const pipeline *p, Py_ssize_t k) {
    const Py_ssize_t start = chunk_start(p, k), next = chunk_start(p, k + 1);
    return (p->steps < next ? p->steps : next) - start;
}

/* Of a chunk's rows (at times, from its first step start to start + n), those at a sample time equal to
 * their stage time bit for bit (every sample of a run whose samples are t0 + i dt, as simulate makes them with
 * sample_dt = dt), copied to sample_rows: a row is a function of its time alone, so it is the row ref_rows would
 * make there. A sample on the boundary of two chunks is the later one's (the run's last: the last chunk's). */
static void copy_samples(pipeline *p, Py_ssize_t start, Py_ssize_t n, const double *times, const double *rows) {
    if (p->sample_t == NULL) return;
    const Py_ssize_t stride = p->job.stride, w = p->job.n_ref, last = start + n < p->steps ? start + n - 1 : start + n;
    for (Py_ssize_t q = start / stride; q < p->n_samples && q * stride <= last; q++) {
        const Py_ssize_t j = 2 * (q * stride - start);
        if (memcmp(&p->sample_t[q], &times[j], sizeof(double)) == 0) {
            memcpy(p->sample_rows + q * w, rows + j * w, (size_t)w * sizeof(double));
            p->sample_made[q] = 1;
        }
    }
}

/* Chunk k's reference into its ring buffer, with a plan and a buffer of times of this thread's, and its rows at
 * the sample times; 0 if it was flagged or memory ran out. */
static int produce(pipeline *p, Py_ssize_t k, const ref_plan *plan, double *times) {
    const Py_ssize_t start = chunk_start(p, k), n = chunk_steps(p, k);
    for (Py_ssize_t j = 0; j <= 2 * n; j++) times[j] = p->t0 + ((double)start + 0.5 * (double)j) * p->job.h;
    double *rows = p->ring[k % RING];
    const Py_ssize_t flagged = ref_rows(plan, times, 2 * n + 1, rows);
    if (flagged < 0) __atomic_store_n(&p->failed, 1, __ATOMIC_RELAXED); /* either thread */
    if (flagged == 0) copy_samples(p, start, n, times, rows);
    return flagged == 0;
}

/* The rows at the sample times no chunk's gave, once every chunk's are made (the integration still running). */
static void produce_samples(pipeline *p) {
    if (p->sample_t == NULL) return;
    const Py_ssize_t w = p->job.n_ref;
    Py_ssize_t rest = 0;
    for (Py_ssize_t q = 0; q < p->n_samples; q++) rest += !p->sample_made[q];
    if (rest == 0) {
        p->samples_done = 1;
        return;
    }
    double *times = malloc(sizeof(double) * (size_t)(rest * (w + 1))), *rows = times + rest;
    if (times == NULL) {
        __atomic_store_n(&p->failed, 1, __ATOMIC_RELAXED);
        return;
    }
    for (Py_ssize_t q = 0, i = 0; q < p->n_samples; q++)
        if (!p->sample_made[q]) times[i++] = p->sample_t[q];
    const Py_ssize_t flagged = ref_rows(p->plan, times, rest, rows);
    if (flagged < 0) __atomic_store_n(&p->failed, 1, __ATOMIC_RELAXED); /* either thread */
    for (Py_ssize_t q = 0, i = 0; flagged == 0 && q < p->n_samples; q++)
        if (!p->sample_made[q]) memcpy(p->sample_rows + q * w, rows + w * i++, (size_t)w * sizeof(double));
    free(times);
    p->samples_done = flagged == 0;
}

/* The steps integrated so far (the mutex held). */
static Py_ssize_t steps_consumed(const pipeline *p) {
    const Py_ssize_t start = chunk_start(p, p->consumed);
    return start < p->steps ? start : p->steps;
}

/* The law's commands and rates at the samples a .. b - 1 (py_commands's, with the reference at the sample times):
 * sample 0 at the initial state, sample q > 0 at row q - 1 of out. */
static void sample_commands(const pipeline *p, Py_ssize_t a, Py_ssize_t b) {
    const rk4_job *job = &p->job;
    const law_entry *law = job->law;
    commands_job at = {law, job->pc, p->sample_rows, p->s_init, p->u, p->cd, job->n_ref, job->plant->n_dy, job->ns,
                       1, job->batch};
    if (a == 0 && b > 0) commands_rows(&at, 0, 1), a = 1;
    if (a >= b) return;
    at.ref += job->n_ref, at.s = job->out, at.u += job->batch * law->n_u, at.rows = p->n_samples - 1;
    if (at.cd != NULL) at.cd += job->batch * law->n_cd;
    commands_rows(&at, a - 1, b - 1);
}

/* The producer, once it made the reference: the commands at the samples whose states the integration has written
 * by now, until it has none left to make (it never waits: the calling thread makes the rest after the run). */
static void commands_behind(pipeline *p) {
    if (p->u == NULL || !p->samples_done) return;
    for (Py_ssize_t made = 0;;) {
        pthread_mutex_lock(&p->mu);
        const Py_ssize_t ready = p->stopping ? -1 : steps_consumed(p) / p->job.stride + 1; /* samples 0 .. ready - 1 */
        pthread_mutex_unlock(&p->mu);
        if (ready <= made) {
            p->commands_made = made;
            return;
        }
        sample_commands(p, made, ready);
        made = ready;
    }
}

/* The next chunk to make, claimed (the mutex held): one whose ring buffer is free, before any flagged one; or -1. */
static Py_ssize_t claim(pipeline *p) {
    if (p->stopping || p->claimed >= p->chunks || p->claimed >= p->flagged_chunk ||
        p->claimed - p->consumed >= RING)
        return -1;
    return p->claimed++;
}

/* Chunk c made (or flagged) by either thread: recorded, the other told (the mutex not held). */
static void made_chunk(pipeline *p, Py_ssize_t c, int ok) {
    pthread_mutex_lock(&p->mu);
    if (ok) p->in_slot[c % RING] = c, p->made++;
    else if (c < p->flagged_chunk) p->flagged_chunk = c;
    pthread_cond_broadcast(&p->cv);
    pthread_mutex_unlock(&p->mu);
}

/* The producer: chunk after chunk, as far ahead as the ring allows; once all are made (by either thread), the rows
 * at the sample times and the commands there. */
static void *producer_main(void *arg) {
    pipeline *p = (pipeline *)arg;
    for (;;) {
        if (p->lag_us > 0) {
            const struct timespec lag = {p->lag_us / 1000000, (p->lag_us % 1000000) * 1000};
            nanosleep(&lag, NULL);
        }
        pthread_mutex_lock(&p->mu);
        Py_ssize_t c;
        while ((c = claim(p)) < 0 && !p->stopping && p->claimed < p->chunks && p->claimed < p->flagged_chunk)
            pthread_cond_wait(&p->cv, &p->mu); /* the ring full */
        pthread_mutex_unlock(&p->mu);
        if (c < 0) break; /* none left to claim, a flagged one, or the run stopped */
        const int ok = produce(p, c, p->plan, p->times);
        made_chunk(p, c, ok);
        if (!ok) break;
    }
    pthread_mutex_lock(&p->mu);
    while (!p->stopping && p->flagged_chunk == p->chunks && p->made < p->chunks) pthread_cond_wait(&p->cv, &p->mu);
    const int all = !p->stopping && p->made == p->chunks;
    pthread_mutex_unlock(&p->mu);
    if (all) {
        produce_samples(p);
        commands_behind(p);
    }
    return NULL;
}

/* A thread of the extension's kept for the producers of runs (started on first use, then waiting for the next
 * run): starting a thread took 23-26 us of each run on the calling thread (clock_gettime), posting a run to this
 * one a few. One run at a time uses it (another starts a thread of its own); a child process after fork starts
 * afresh. */
static struct {
    pthread_mutex_t mu;
    pthread_cond_t cv;
    int started, taken; /* taken: a run is using it */
    pipeline *run;      /* the run to produce for (NULL: none, or made) */
} HELPER = {PTHREAD_MUTEX_INITIALIZER, PTHREAD_COND_INITIALIZER, 0, 0, NULL};

static void *helper_main(void *arg) {
    (void)arg;
    pthread_mutex_lock(&HELPER.mu);
    for (;;) {
        while (HELPER.run == NULL) pthread_cond_wait(&HELPER.cv, &HELPER.mu);
        pipeline *p = HELPER.run;
        pthread_mutex_unlock(&HELPER.mu);
        producer_main(p);
        pthread_mutex_lock(&HELPER.mu);
        HELPER.run = NULL;
        pthread_cond_broadcast(&HELPER.cv);
    }
    return NULL;
}

static void helper_after_fork(void) { /* the child has the calling thread only */
    pthread_mutex_init(&HELPER.mu, NULL);
    pthread_cond_init(&HELPER.cv, NULL);
    HELPER.started = HELPER.taken = 0, HELPER.run = NULL;
}

/* p's producer on the kept thread (1), on a thread of its own (2, into *own), or none (0). */
static int start_producer(pipeline *p, pthread_t *own) {
    pthread_mutex_lock(&HELPER.mu);
    int kept = !HELPER.taken;
    if (kept && !HELPER.started) {
        pthread_t id;
        kept = HELPER.started = pthread_create(&id, NULL, helper_main, NULL) == 0;
        if (kept) pthread_detach(id);
    }
    if (kept) HELPER.taken = 1, HELPER.run = p, pthread_cond_broadcast(&HELPER.cv);
    pthread_mutex_unlock(&HELPER.mu);
    if (kept) return 1;
    return pthread_create(own, NULL, producer_main, p) == 0 ? 2 : 0;
}

/* The end of p's producer started by start_producer. */
static void join_producer(pipeline *p, int how, pthread_t own) {
    if (how == 2) {
        pthread_join(own, NULL);
        return;
    }
    pthread_mutex_lock(&HELPER.mu);
    while (HELPER.run == p) pthread_cond_wait(&HELPER.cv, &HELPER.mu);
    HELPER.taken = 0;
    pthread_mutex_unlock(&HELPER.mu);
}

/* Chunk k integrated from its ring buffer: the first bad step (of the run), or -1. */
static Py_ssize_t consume(pipeline *p, Py_ssize_t k, double *s0, double *out0) {
    const Py_ssize_t start = chunk_start(p, k);
    rk4_job job = p->job;
    job.ref = p->ring[k % RING], job.n = chunk_steps(p, k), job.s = s0;
    job.out = out0 + (start / job.stride) * job.batch * job.ns;
    const Py_ssize_t bad = rk4_loop(&job, 1);
    return bad < 0 ? -1 : start + bad;
}

/* The run; *done receives the steps integrated (all, or up to the flagged chunk, or to the chunk that went bad). */
static Py_ssize_t pipeline_run(pipeline *p, Py_ssize_t *done) {
    Py_ssize_t bad = -1;
    double *s0 = p->job.s, *out0 = p->job.out;
    *done = 0;
    pthread_t producer; /* started first: it makes chunk 1 on while this thread makes and integrates chunk 0 */
    memset(&producer, 0, sizeof producer); /* (a thread of its own only) */
    p->claimed = 1; /* chunk 0: made here, while the producer starts on chunk 1 */
    for (int r = 0; r < RING; r++) p->in_slot[r] = -1;
    const int how = p->helper && p->chunks > 1 ? start_producer(p, &producer) : 0, threaded = how != 0;
    made_chunk(p, 0, produce(p, 0, p->plan0, p->times0));
    for (Py_ssize_t k = 0; k < p->chunks; k++) {
        /* Chunk k's rows, or a flagged chunk: while they are not made, wait; where no thread has taken chunk k
         * yet, make it here (without a producer, each chunk just before it; with one, where it has not taken it
         * STALLED_US after this thread began to wait: it is not running, its CPU taken or asleep). */
        int ready, stalled = !threaded;
        for (;;) {
            pthread_mutex_lock(&p->mu);
            ready = p->in_slot[k % RING] == k;
            if (ready || p->flagged_chunk <= k) {
                pthread_mutex_unlock(&p->mu);
                break;
            }
            const Py_ssize_t c = p->claimed == k && stalled ? claim(p) : -1;
            if (c < 0) {
                if (p->claimed == k && !stalled) {
                    struct timespec until;
                    clock_gettime(CLOCK_REALTIME, &until);
                    until.tv_nsec += STALLED_US * 1000;
                    if (until.tv_nsec >= 1000000000) until.tv_sec++, until.tv_nsec -= 1000000000;
                    stalled = pthread_cond_timedwait(&p->cv, &p->mu, &until) == ETIMEDOUT;
                } else {
                    pthread_cond_wait(&p->cv, &p->mu);
                }
                pthread_mutex_unlock(&p->mu);
                continue;
            }
            pthread_mutex_unlock(&p->mu);
            made_chunk(p, c, produce(p, c, p->plan0, p->times0));
        }
        if (!ready) break;
        const Py_ssize_t got = consume(p, k, s0, out0);
        *done = chunk_start(p, k) + chunk_steps(p, k);
        if (got >= 0 && bad < 0) bad = got;
        pthread_mutex_lock(&p->mu);
        p->consumed = k + 1;
        if (bad >= 0 && p->stop_on_bad) p->stopping = 1;
        pthread_cond_broadcast(&p->cv);
        pthread_mutex_unlock(&p->mu);
        if (bad >= 0 && p->stop_on_bad) break;
    }
    if (!threaded && *done == p->steps) produce_samples(p);
    if (threaded) {
        pthread_mutex_lock(&p->mu);
        if (*done < p->steps) p->stopping = 1; /* else the producer ends by itself, after the samples' rows */
        pthread_cond_broadcast(&p->cv);
        pthread_mutex_unlock(&p->mu);
        join_producer(p, how, producer);
    }
    if (*done == p->steps && p->u != NULL && p->samples_done) { /* the commands the producer did not make */
        sample_commands(p, p->commands_made, p->n_samples);
        p->commands_done = 1;
    }
    return bad;
}

/* rk4_flat(law, plant, pc, pp, s, h, n, stride, out, t0, first, chunk, stop_on_bad, trajectory, poles_x, poles_y,
 * n_poles, fused, sample_t, sample_rows, helper, u, cd) -> (bad, done, samples, commands)
 *
 * rk4 (see py_rk4) of n steps with the reference rows of a flatness law (flat_reference's plan, arguments 13 to 17)
 * at the stage times t0 + (step + j / 2) h, computed here: chunk after chunk (the first of `first` steps, growing by
 * a quarter up to `chunk`, all multiples of stride), the first on this thread, with `helper` (1; the tests' -d: one
 * that pauses d us before each chunk) the others on a second one, RING chunks ahead of the integration (no Python
 * and no GIL between; this thread makes a chunk it needs itself where that one has not taken it STALLED_US after
 * this one began to wait), with helper 0 each on this thread just before it is integrated (the same bits either
 * way). bad: the first step after which a sampled state was not finite, or -1 (with
 * stop_on_bad, the run ends after that chunk); done: the steps integrated, fewer than n where a chunk's synthesis
 * was flagged (the caller then takes the path that names the error) or the run stopped on a bad state. The
 * reference is also computed at the times sample_t (T,) into sample_rows (T, n_ref) (both None: not) once the
 * chunks' are made; samples: whether they were (not where a run ended early or they were flagged). With those, u
 * (T, batch, n_u) and cd (T, batch, n_cd) or None receive the law's commands and rates at the samples (as
 * py_commands computes them, at the initial state and the rows of out), on the second thread behind the
 * integration; commands: whether they were made (not where the samples' rows were not, or the run ended early). */
static PyObject *py_rk4_flat(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 23) {
        PyErr_SetString(PyExc_TypeError, "rk4_flat takes 23 arguments");
        return NULL;
    }
    int li = entry_index(args[0], N_LAWS, "law"), pi = li < 0 ? -1 : entry_index(args[1], N_PLANTS, "plant");
    if (pi < 0) return NULL;
    const law_entry *law = &LAWS[li];
    const double h = PyFloat_AsDouble(args[5]), t0 = PyFloat_AsDouble(args[9]);
    const Py_ssize_t n = PyLong_AsSsize_t(args[6]), stride = PyLong_AsSsize_t(args[7]);
    const Py_ssize_t first = PyLong_AsSsize_t(args[10]), chunk = PyLong_AsSsize_t(args[11]);
    const int stop_on_bad = PyObject_IsTrue(args[12]);
    const long helper = PyLong_AsLong(args[20]); /* 0: none; 1: a second thread; -d: one that pauses d us a chunk */
    if (PyErr_Occurred() || stop_on_bad < 0) return NULL;
    if (n < 0 || stride < 1 || n % stride != 0 || first < stride || first % stride != 0 || chunk < stride ||
        chunk % stride != 0) {
        PyErr_SetString(PyExc_ValueError, "rk4_flat: needs n >= 0 and n, first and chunk positive multiples of stride");
        return NULL;
    }
    rk4_job job;
    if (!rk4_job_of("rk4_flat", li, pi, args[2], args[3], NULL, 0, args[4], args[8], h, n, stride, &job)) return NULL;
    ref_plan plan;
    const long m = PyLong_AsLong(args[16]);
    if (m == -1 && PyErr_Occurred()) return NULL;
    const Py_ssize_t width = law->n_r > 2 * m ? law->n_r : 2 * m; /* the plan checks that the columns fit */
    if (!ref_plan_of(args + 13, width, &plan)) return NULL;
    if (plan.c + 2 * m != law->n_r || plan.tapes[0].n_roots != plan.c) {
        free(plan.work);
        PyErr_Format(PyExc_ValueError, "rk4_flat: the plan's rows do not make the reference %s reads", law->name);
        return NULL;
    }
    ref_plan plan0 = plan; /* chunk 0's, made on this thread while the producer starts on chunk 1 */
    plan0.work = NULL;
    double *buffers = NULL;
    job.n_ref = width; /* its ref and n: each chunk's */
    pipeline p = {.job = job, .plan = &plan,
                  .plan0 = &plan0, .t0 = t0, .steps = n, .first = first < n ? first : n, .chunk = chunk,
                  .stop_on_bad = stop_on_bad, .helper = helper != 0, .lag_us = helper < 0 ? -helper : 0};
    if (!ref_plan_work(&plan0)) goto fail;
    if (args[18] != Py_None || args[19] != Py_None) {
        PyArrayObject *st = typed(args[18], NPY_DOUBLE, 1), *sr = typed(args[19], NPY_DOUBLE, 2);
        if (st == NULL || sr == NULL || !PyArray_ISWRITEABLE(sr) || PyArray_DIM(sr, 0) != PyArray_DIM(st, 0) ||
            PyArray_DIM(sr, 1) != width) {
            PyErr_SetString(PyExc_ValueError, "rk4_flat: needs sample_t (T,) and writable C-contiguous float64 "
                                              "sample_rows (T, n_ref), or None for both");
            goto fail;
        }
        p.sample_t = PyArray_DATA(st), p.sample_rows = PyArray_DATA(sr), p.n_samples = PyArray_DIM(st, 0);
        Py_ssize_t n_u = 0, n_cd = 0;
        p.u = args[21] == Py_None ? NULL : get_doubles(args[21], &n_u, 1, "u");
        p.cd = p.u == NULL || args[22] == Py_None ? NULL : get_doubles(args[22], &n_cd, 1, "cd");
        const Py_ssize_t rows = p.n_samples * job.batch;
        if (PyErr_Occurred() || (p.u != NULL && n_u != rows * law->n_u) || (p.cd != NULL && n_cd != rows * law->n_cd) ||
            (p.u == NULL && args[22] != Py_None)) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "rk4_flat: needs u (T, ..., n_u) and cd (T, ..., n_cd) writable "
                                                  "C-contiguous float64, or None (cd only with u)");
            goto fail;
        }
        const size_t flags = (size_t)(p.n_samples + 8) / 8 * 8; /* the flags, then (with u) the first sample's state */
        p.sample_made = calloc(flags + (p.u != NULL ? sizeof(double) * (size_t)(job.batch * job.ns) : 0), 1);
        if (p.sample_made == NULL) {
            PyErr_NoMemory();
            goto fail;
        }
        if (p.u != NULL) { /* copied before the run changes s */
            double *init = (double *)(void *)(p.sample_made + flags);
            memcpy(init, job.s, sizeof(double) * (size_t)(job.batch * job.ns));
            p.s_init = init;
        }
    } else if (args[21] != Py_None || args[22] != Py_None) {
        PyErr_SetString(PyExc_ValueError, "rk4_flat: the commands at the samples need the sample times");
        goto fail;
    }
    p.chunks = 0;
    while (chunk_start(&p, p.chunks) < n) p.chunks++;
    const Py_ssize_t longest = chunk > p.first ? chunk : p.first, biggest = longest < n ? longest : n; /* no chunk is longer */
    buffers = p.chunks ? malloc(sizeof(double) * (size_t)((RING * width + 2) * (2 * biggest + 1))) : NULL;
    if (p.chunks && buffers == NULL) {
        PyErr_NoMemory();
        goto fail;
    }
    for (int r = 0; r < RING; r++) p.ring[r] = buffers + r * width * (2 * biggest + 1);
    p.times = buffers + RING * width * (2 * biggest + 1);
    p.times0 = p.times + 2 * biggest + 1;
    p.flagged_chunk = p.chunks;
    pthread_mutex_init(&p.mu, NULL);
    pthread_cond_init(&p.cv, NULL);
    Py_ssize_t bad = -1, done = 0;
    if (p.chunks) {
        Py_BEGIN_ALLOW_THREADS
        bad = pipeline_run(&p, &done);
        Py_END_ALLOW_THREADS
    }
    pthread_cond_destroy(&p.cv);
    pthread_mutex_destroy(&p.mu);
    free(buffers);
    free(plan.work);
    free(plan0.work);
    free(p.sample_made);
    if (p.failed) return PyErr_NoMemory();
    return Py_BuildValue("(nnOO)", bad, done, p.samples_done ? Py_True : Py_False,
                         p.commands_done ? Py_True : Py_False);
fail: /* an exception set; nothing run */
    free(buffers);
    free(plan.work);
    free(plan0.work);
    free(p.sample_made);
    return NULL;
}

/* hold(plant, pp, y, u, h, n): n RK4 steps of h of each robot's plant under its held command, y in place: y holds
 * B rows of the plant's state, u B rows of its command (or one row for all); varipole._rk4.rk4_step operation for
 * operation, the heading's cosine and sine from the C library at every stage (as the sampled loop's Python path
 * for one robot takes them). Each robot's arithmetic is its own: the same bits alone and in any batch. */
static PyObject *py_hold(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "hold takes 6 arguments");
        return NULL;
    }
    const int pi = entry_index(args[0], N_PLANTS, "plant");
    if (pi < 0) return NULL;
    const plant_entry *plant = &PLANTS[pi];
    const double h = PyFloat_AsDouble(args[4]);
    const Py_ssize_t n = PyLong_AsSsize_t(args[5]);
    if (PyErr_Occurred()) return NULL;
    if (n < 0) {
        PyErr_SetString(PyExc_ValueError, "hold: needs n >= 0 steps");
        return NULL;
    }
    Py_ssize_t n_pp, n_y, n_u;
    const double *pp = get_doubles(args[1], &n_pp, 0, "pp");
    double *y = pp ? get_doubles(args[2], &n_y, 1, "y") : NULL;
    const double *u = y ? get_doubles(args[3], &n_u, 0, "u") : NULL;
    if (u == NULL) return NULL;
    const int ny = plant->n_dy, nu = plant->n_u;
    if (ny > MAX_STATE || ny <= HEADING) {
        PyErr_Format(PyExc_ValueError, "hold: %s has no heading in a state of %d", plant->name, ny);
        return NULL;
    }
    const Py_ssize_t batch = n_y / ny;
    if (n_pp < plant->n_p) return bad_size("pp", plant->n_p, n_pp);
    if (batch < 1 || batch * ny != n_y) {
        PyErr_Format(PyExc_ValueError, "y: needs a positive multiple of %d float64 values; got %zd", ny, n_y);
        return NULL;
    }
    if (n_u != nu && n_u != batch * nu) {
        PyErr_Format(PyExc_ValueError, "u: needs %d or %zd float64 values; got %zd", nu, batch * nu, n_u);
        return NULL;
    }
    const Py_ssize_t u_stride = n_u == nu ? 0 : nu;
    const double h2 = 0.5 * h, h6 = h / 6.0;
    double k[4][MAX_STATE], st[MAX_STATE];
    PyThreadState *released = batch * n >= 64 ? PyEval_SaveThread() : NULL; /* one robot's step: not worth it */
    for (Py_ssize_t b = 0; b < batch; b++) {
        double *x = y + b * ny;
        const double *ub = u + b * u_stride;
        for (Py_ssize_t i = 0; i < n; i++) {
            plant->f(pp, x, ub, cos(x[HEADING]), sin(x[HEADING]), k[0]);
            for (int j = 0; j < ny; j++) st[j] = x[j] + h2 * k[0][j];
            plant->f(pp, st, ub, cos(st[HEADING]), sin(st[HEADING]), k[1]);
            for (int j = 0; j < ny; j++) st[j] = x[j] + h2 * k[1][j];
            plant->f(pp, st, ub, cos(st[HEADING]), sin(st[HEADING]), k[2]);
            for (int j = 0; j < ny; j++) st[j] = x[j] + h * k[2][j];
            plant->f(pp, st, ub, cos(st[HEADING]), sin(st[HEADING]), k[3]);
            for (int j = 0; j < ny; j++) x[j] = x[j] + h6 * (k[0][j] + 2.0 * (k[1][j] + k[2][j]) + k[3][j]);
        }
    }
    if (released != NULL) PyEval_RestoreThread(released);
    Py_RETURN_NONE;
}

/* A cache of numpy's data buffers, for the arrays made within reused_memory() (numpy's PyDataMem_Handler, set for
 * the calling thread's context only). A simulation computes its reference chunk after chunk: the same few sizes
 * of temporaries, hundreds of kilobytes each, made and freed again and again. Freed at the top of the heap, the C
 * library gives such memory back to the system, and the next chunk faults every page in anew. This handler keeps
 * the buffers of at least CACHE_MIN bytes that its arrays free (up to CACHE_BYTES in all, the oldest given back
 * first) and hands them out again for the same size, in later runs too. A mutex guards the cache (numpy frees
 * an array in whichever thread drops it). */
#define CACHE_SLOTS 64
#define CACHE_MIN 16384
#define CACHE_BYTES (16u << 20)

static struct {
    void *ptr[CACHE_SLOTS];
    size_t size[CACHE_SLOTS];
    size_t bytes;
    int count;
} cache;
static pthread_mutex_t cache_lock = PTHREAD_MUTEX_INITIALIZER;

/* Entry i out of the cache (the lock held): its buffer. */
static void *cache_take(int i) {
    void *p = cache.ptr[i];
    cache.bytes -= cache.size[i];
    cache.count--;
    memmove(cache.ptr + i, cache.ptr + i + 1, sizeof(void *) * (size_t)(cache.count - i));
    memmove(cache.size + i, cache.size + i + 1, sizeof(size_t) * (size_t)(cache.count - i));
    return p;
}

static void *cache_malloc(void *ctx, size_t size) {
    (void)ctx;
    void *p = NULL;
    if (size >= CACHE_MIN) {
        pthread_mutex_lock(&cache_lock);
        for (int i = cache.count - 1; i >= 0 && p == NULL; i--)
            if (cache.size[i] == size) p = cache_take(i);
        pthread_mutex_unlock(&cache_lock);
    }
    return p != NULL ? p : malloc(size);
}

static void *cache_calloc(void *ctx, size_t nelem, size_t elsize) {
    if (elsize != 0 && nelem > ((size_t)-1) / elsize) return NULL;
    const size_t size = nelem * elsize;
    if (size < CACHE_MIN) return calloc(nelem, elsize);
    void *p = cache_malloc(ctx, size);
    if (p != NULL) memset(p, 0, size);
    return p;
}

static void *cache_realloc(void *ctx, void *ptr, size_t size) {
    (void)ctx;
    return realloc(ptr, size);
}

static void cache_free(void *ctx, void *ptr, size_t size) {
    (void)ctx;
    if (ptr == NULL || size < CACHE_MIN || size > CACHE_BYTES) {
        free(ptr);
        return;
    }
    pthread_mutex_lock(&cache_lock);
    while (cache.count == CACHE_SLOTS || cache.bytes + size > CACHE_BYTES) free(cache_take(0)); /* the oldest */
    cache.ptr[cache.count] = ptr, cache.size[cache.count] = size, cache.count++;
    cache.bytes += size;
    pthread_mutex_unlock(&cache_lock);
}

static PyDataMem_Handler cache_handler = {
    "varipole_reuse", 1, {NULL, cache_malloc, cache_calloc, cache_realloc, cache_free}};

/* reuse_memory() -> the previous handler: numpy's buffers of this thread's context through the cache until
 * restore_memory(previous). */
static PyObject *py_reuse_memory(PyObject *self, PyObject *unused) {
    (void)self, (void)unused;
    PyObject *capsule = PyCapsule_New(&cache_handler, "mem_handler", NULL);
    if (capsule == NULL) return NULL;
    PyObject *previous = PyDataMem_SetHandler(capsule);
    Py_DECREF(capsule);
    return previous;
}

static PyObject *py_restore_memory(PyObject *self, PyObject *previous) {
    (void)self;
    PyObject *mine = PyDataMem_SetHandler(previous);
    if (mine == NULL) return NULL;
    Py_DECREF(mine);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"synthesis", (PyCFunction)(void (*)(void))py_synthesis, METH_FASTCALL,
     "synthesis(rho, alpha_r, alpha_i, flags): the PD-spectral gains at every point"},
    {"flat_reference", (PyCFunction)(void (*)(void))py_flat_reference, METH_FASTCALL,
     "flat_reference(trajectory, poles_x, poles_y, n_poles, fused, t, rows) -> flagged points: the flatness laws' "
     "reference rows"},
    {"rk4_flat", (PyCFunction)(void (*)(void))py_rk4_flat, METH_FASTCALL,
     "rk4_flat(law, plant, pc, pp, s, h, n, stride, out, t0, first, chunk, stop_on_bad, trajectory, poles_x, "
     "poles_y, n_poles, fused, sample_t, sample_rows, helper, u, cd) -> (bad, done, samples, commands): rk4 with a "
     "flatness law's reference computed beside it (helper: on a second thread), and its commands at the samples"},
    {"hold", (PyCFunction)(void (*)(void))py_hold, METH_FASTCALL,
     "hold(plant, pp, y, u, h, n): n RK4 steps of each robot's plant under its held command, y in place"},
    {"rk4", (PyCFunction)(void (*)(void))py_rk4, METH_FASTCALL,
     "rk4(law, plant, pc, pp, ref, s, h, n, stride, out, n_ref[, threads]) -> first non-finite step or -1"},
    {"commands", (PyCFunction)(void (*)(void))py_commands, METH_FASTCALL,
     "commands(law, pc, ref, s, u, n_ref, ny[, threads[, cd]]): the law's commands (and rates) at given states"},
    {"bind", (PyCFunction)(void (*)(void))py_bind, METH_FASTCALL, "bind(law, n_r, n_y, n_c, p) -> f(r, y, c)"},
    {"reuse_memory", py_reuse_memory, METH_NOARGS,
     "reuse_memory() -> previous: numpy's buffers of this context kept and reused until restore_memory(previous)"},
    {"restore_memory", py_restore_memory, METH_O, "restore_memory(previous): numpy's allocator as before"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ckernels", "The generated C kernels and their RK4 loop.",
                                    -1, methods};

PyMODINIT_FUNC PyInit__ckernels(void) {
    import_array();
    if (pthread_atfork(NULL, NULL, helper_after_fork) != 0) {
        PyErr_SetString(PyExc_ImportError, "_ckernels: pthread_atfork failed");
        return NULL;
    }
    if (PyType_Ready(&BoundLawType) < 0) return NULL;
    PyObject *m = PyModule_Create(&module);
    if (m == NULL) return NULL;
    PyObject *laws = PyDict_New(), *plants = PyDict_New();
    if (laws == NULL || plants == NULL) goto fail;
    for (int i = 0; i < N_LAWS; i++) {
        const law_entry *e = &LAWS[i];
        PyObject *v = Py_BuildValue("(iiiiiii)", i, e->n_p, e->n_r, e->n_y, e->n_c, e->n_u, e->n_cd);
        if (v == NULL || PyDict_SetItemString(laws, e->name, v) < 0) goto fail;
        Py_DECREF(v);
    }
    for (int i = 0; i < N_PLANTS; i++) {
        const plant_entry *e = &PLANTS[i];
        PyObject *v = Py_BuildValue("(iiiii)", i, e->n_p, e->n_y, e->n_u, e->n_dy);
        if (v == NULL || PyDict_SetItemString(plants, e->name, v) < 0) goto fail;
        Py_DECREF(v);
    }
    if (PyModule_AddStringConstant(m, "KERNELS_DIGEST", KERNELS_DIGEST) < 0) goto fail;
    if (PyModule_AddObject(m, "LAWS", laws) < 0) goto fail;
    laws = NULL;
    if (PyModule_AddObject(m, "PLANTS", plants) < 0) goto fail;
    return m;
fail:
    Py_XDECREF(laws);
    Py_XDECREF(plants);
    Py_DECREF(m);
    return NULL;
}
