/* The expression tape's interpreter as a C API: what varipole.expressions._ctape exports (as the capsule
 * TAPE_VM_CAPSULE, its attribute VM) for other extensions to run tapes on blocks of their own, without Python
 * between (varipole._ckernels' reference rows of the flatness laws).
 *
 * A block holds slot s of time i at r[s * block + i] (real tapes) or at the complex r[s * block + i] (complex
 * tapes, as interleaved doubles); slot 0 holds t, slots 1 .. nc the constants, which block_init writes. */
#ifndef VARIPOLE_TAPE_VM_H
#define VARIPOLE_TAPE_VM_H

#include <Python.h>
#include <stdint.h>

#define TAPE_VM_CAPSULE "varipole.expressions._ctape.VM"

typedef struct {
    /* Times per block. */
    int block;
    /* Whether every instruction (n_code rows of 5) reads and writes slots below n_slots and writes none of t and
     * the nc constants; 0 otherwise. */
    int (*valid)(const int64_t *code, Py_ssize_t n_code, Py_ssize_t nc, Py_ssize_t n_slots);
    /* The constants (nc of them, `width` doubles each: 1 real, 2 complex) into every time of slots 1 .. nc. */
    void (*block_init)(double *r, const double *constants, Py_ssize_t nc, int width);
    /* The program on the first m times of a block (t already in slot 0). */
    void (*run_real)(const int64_t *code, Py_ssize_t n_code, double *r, int m, Py_ssize_t nc);
    /* The complex program, products fused (fma) when `fused` is nonzero, as numpy's are on FMA hardware. */
    void (*run_complex)(const int64_t *code, Py_ssize_t n_code, double *r, int m, int fused);
} tape_vm;

#endif
