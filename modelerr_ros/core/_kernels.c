/*
 * Copyright 2026 modelerr_ros developers
 *
 * Licensed under the Apache License, Version 2.0 (the "License");
 * you may not use this file except in compliance with the License.
 * You may obtain a copy of the License at
 *
 *     http://www.apache.org/licenses/LICENSE-2.0
 *
 * Unless required by applicable law or agreed to in writing, software
 * distributed under the License is distributed on an "AS IS" BASIS,
 * WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
 * See the License for the specific language governing permissions and
 * limitations under the License.
 */

/*
 * Compiled inner loops of the sensitivity recursions (modelerr_ros.core.sensitivity).
 *
 * The recursions are sequential in the sample index and tiny per sample (a few states), so
 * in NumPy they cost either one call per sample or a banded solve with ten times the needed
 * memory traffic. Here each is one pass over the samples with its state in registers.
 *
 * Arrays come in through the buffer protocol (C-contiguous float64, int64 for indices): no
 * NumPy headers are needed to build this module. The Python wrappers check shapes and
 * layouts; the functions here check that every buffer is at least as long as the loops read
 * or write, so a wrong call raises ValueError instead of touching memory it does not own.
 * The loops run without the GIL.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "_buffers.h"

/*
 * Where the compiler can (GCC on x86-64 Linux with glibc), the recursions are built twice,
 * for the baseline x86-64 and for AVX2, and the loader picks the one the CPU runs (an
 * ifunc): four lanes per register instead of two, the same products and sums in the same
 * order (no fused multiply-add), so the same numbers on every CPU.
 */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__) \
    && defined(__GLIBC__)
#define VECTOR_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define VECTOR_CLONES
#endif

/* acc + a . x over n values, in order (every recursion and output row here sums this way) */
static inline double
dot_from(double acc, const double *a, const double *x, Py_ssize_t n)
{
    for (Py_ssize_t j = 0; j < n; j++) {
        acc += a[j] * x[j];
    }
    return acc;
}

PyDoc_STRVAR(recurse_doc,
"recurse(A, Z, c, N, d)\n"
"\n"
"In place: for each of the c systems, Z[k, p + 1] += A @ Z[k, p] for p = 0 .. N-2.\n"
"Z (c, N, d) holds z0 in sample 0 and the forcing of interval p in sample p + 1;\n"
"A is (d, d). The sum runs over A's columns in order, as a forward substitution does.");

static PyObject *
recurse(PyObject *self, PyObject *args)
{
    PyObject *oa, *oz;
    Py_ssize_t c, n_samp, d;
    if (!PyArg_ParseTuple(args, "OOnnn", &oa, &oz, &c, &n_samp, &d)) {
        return NULL;
    }
    Py_buffer v[2];
    const ArrayArg arg[2] = {{oa, "A", 'd', 0, 0, MUL(d, d)},
                             {oz, "Z", 'd', 1, 0, MUL3(c, n_samp, d)}};
    PyObject *ret = NULL;
    if (get_buffers(arg, v, 2) != 0) {
        return NULL;
    }
    {
        const double *A = (const double *)v[0].buf;
        double *Z = (double *)v[1].buf;
        Py_BEGIN_ALLOW_THREADS
        for (Py_ssize_t k = 0; k < c; k++) {
            double *zk = Z + k * n_samp * d;
            for (Py_ssize_t p = 0; p + 1 < n_samp; p++) {
                const double *cur = zk + p * d;
                double *nxt = zk + (p + 1) * d;
                for (Py_ssize_t i = 0; i < d; i++) {
                    nxt[i] = dot_from(nxt[i], A + i * d, cur, d);
                }
            }
        }
        Py_END_ALLOW_THREADS
        ret = Py_None;
        Py_INCREF(ret);
    }
    release_buffers(v, 2);
    return ret;
}

/*
 * The samples in chunks that stay in cache; within a chunk one entry after the other, its
 * state in registers (the state count NS a constant for small models, so the compiler
 * unrolls the products). Per sample: the output row, then the update s <- M s + G x + H u
 * (forcing first, then M's columns in order).
 */
#define SENS_CHUNK 256
#define SENS_LOOP(NS)                                                              \
    do {                                                                                  \
        const Py_ssize_t ns_ = (NS);                                                      \
        for (Py_ssize_t p0 = 0; p0 < n_samp; p0 += SENS_CHUNK) {                          \
            const Py_ssize_t p1 = n_samp - p0 < SENS_CHUNK ? n_samp : p0 + SENS_CHUNK;    \
            for (Py_ssize_t k = 0; k < n_ent; k++) {                                      \
                double s[(NS) > 0 && (NS) <= 8 ? (NS) : 1];                               \
                double t[(NS) > 0 && (NS) <= 8 ? (NS) : 1];                               \
                double *restrict keep = state + k * ns_;                                  \
                double *restrict sk = (NS) <= 8 ? s : tmp_big;                            \
                double *restrict tk = (NS) <= 8 ? t : tmp_big + ns_;                      \
                const double *restrict gk = G + k * ns_ * ns_;                            \
                const double *restrict hk = H + k * ns_ * r;                              \
                const int ug = use[2 * k], uh = use[2 * k + 1];                           \
                double *restrict out = S + cols[k];                                       \
                for (Py_ssize_t i = 0; i < ns_; i++) {                                    \
                    sk[i] = keep[i];                                                      \
                }                                                                         \
                for (Py_ssize_t p = p0; p < p1; p++) {                                    \
                    const double *restrict x = X + p * ns_, *restrict u = U + p * r;      \
                    double *restrict srow = out + p * m * q_all;                          \
                    for (Py_ssize_t o = 0; o < m; o++) {                                  \
                        const double *restrict co = C + o * ns_;                          \
                        double acc = 0.0;                                                 \
                        for (Py_ssize_t i = 0; i < ns_; i++) {                            \
                            acc += co[i] * sk[i];                                         \
                        }                                                                 \
                        srow[o * q_all] = acc;                                            \
                    }                                                                     \
                    for (Py_ssize_t i = 0; i < ns_; i++) {                                \
                        double f = 0.0;                                                   \
                        if (ug) {                                                         \
                            for (Py_ssize_t j = 0; j < ns_; j++) {                        \
                                f += gk[i * ns_ + j] * x[j];                              \
                            }                                                             \
                        }                                                                 \
                        if (uh) {                                                         \
                            for (Py_ssize_t l = 0; l < r; l++) {                          \
                                f += hk[i * r + l] * u[l];                                \
                            }                                                             \
                        }                                                                 \
                        const double *restrict row = M + i * ns_;                         \
                        for (Py_ssize_t j = 0; j < ns_; j++) {                            \
                            f += row[j] * sk[j];                                          \
                        }                                                                 \
                        tk[i] = f;                                                        \
                    }                                                                     \
                    for (Py_ssize_t i = 0; i < ns_; i++) {                                \
                        sk[i] = tk[i];                                                    \
                    }                                                                     \
                }                                                                         \
                for (Py_ssize_t i = 0; i < ns_; i++) {                                    \
                    keep[i] = sk[i];                                                      \
                }                                                                         \
            }                                                                             \
        }                                                                                 \
    } while (0)

/*
 * The same recursion four entries at a time (small state counts): the entries of a block on
 * the innermost axis, so each product is four independent multiply-adds the compiler puts in
 * vector registers, and four dependency chains run side by side. Entries past K in the last
 * block have zero forcing and are not written. Per entry the same sums in the same order as
 * SENS_LOOP (a block whose other entries have a state or input term adds exact zeros for an
 * entry without one).
 */
#define SENS_BLOCK 4
#define SENS_LOOP4(NS)                                                                    \
    do {                                                                                  \
        enum { ns_ = (NS), kb_ = SENS_BLOCK };                                            \
        double gt[ns_][ns_][kb_], mt[ns_][ns_], ht[ns_ * kb_ * 8 + 1];                \
        for (Py_ssize_t i = 0; i < ns_; i++) {                                            \
            for (Py_ssize_t j = 0; j < ns_; j++) {                                        \
                mt[i][j] = M[i * ns_ + j];                                                \
            }                                                                             \
        }                                                                                 \
        for (Py_ssize_t k0 = 0; k0 < n_ent; k0 += kb_) {                                  \
            const Py_ssize_t kb = n_ent - k0 < kb_ ? n_ent - k0 : kb_;                    \
            int ug = 0, uh = 0;                                                           \
            for (Py_ssize_t i = 0; i < ns_; i++) {                                        \
                for (Py_ssize_t b = 0; b < kb_; b++) {                                    \
                    for (Py_ssize_t j = 0; j < ns_; j++) {                                \
                        gt[i][j][b] = b < kb ? G[((k0 + b) * ns_ + i) * ns_ + j] : 0.0;   \
                    }                                                                     \
                    for (Py_ssize_t l = 0; l < r; l++) {                                  \
                        ht[(i * r + l) * kb_ + b] =                                       \
                            b < kb ? H[((k0 + b) * ns_ + i) * r + l] : 0.0;               \
                    }                                                                     \
                }                                                                         \
            }                                                                             \
            for (Py_ssize_t b = 0; b < kb; b++) {                                         \
                ug |= use[2 * (k0 + b)];                                                  \
                uh |= use[2 * (k0 + b) + 1];                                              \
            }                                                                             \
            double sv[ns_][kb_], tv[ns_][kb_];                                            \
            for (Py_ssize_t i = 0; i < ns_; i++) {                                        \
                for (Py_ssize_t b = 0; b < kb_; b++) {                                    \
                    sv[i][b] = b < kb ? state[(k0 + b) * ns_ + i] : 0.0;                  \
                }                                                                         \
            }                                                                             \
            for (Py_ssize_t p = 0; p < n_samp; p++) {                                     \
                const double *restrict x = X + p * ns_, *restrict u = U + p * r;          \
                double *restrict srow = S + p * m * q_all;                                \
                for (Py_ssize_t o = 0; o < m; o++) {                                      \
                    const double *restrict co = C + o * ns_;                              \
                    double acc[kb_] = {0.0};                                              \
                    for (Py_ssize_t i = 0; i < ns_; i++) {                                \
                        for (Py_ssize_t b = 0; b < kb_; b++) {                            \
                            acc[b] += co[i] * sv[i][b];                                   \
                        }                                                                 \
                    }                                                                     \
                    for (Py_ssize_t b = 0; b < kb; b++) {                                 \
                        srow[o * q_all + cols[k0 + b]] = acc[b];                          \
                    }                                                                     \
                }                                                                         \
                for (Py_ssize_t i = 0; i < ns_; i++) {                                    \
                    double f[kb_] = {0.0};                                                \
                    if (ug) {                                                             \
                        for (Py_ssize_t j = 0; j < ns_; j++) {                            \
                            for (Py_ssize_t b = 0; b < kb_; b++) {                        \
                                f[b] += gt[i][j][b] * x[j];                               \
                            }                                                             \
                        }                                                                 \
                    }                                                                     \
                    if (uh) {                                                             \
                        for (Py_ssize_t l = 0; l < r; l++) {                              \
                            for (Py_ssize_t b = 0; b < kb_; b++) {                        \
                                f[b] += ht[(i * r + l) * kb_ + b] * u[l];                 \
                            }                                                             \
                        }                                                                 \
                    }                                                                     \
                    for (Py_ssize_t j = 0; j < ns_; j++) {                                \
                        for (Py_ssize_t b = 0; b < kb_; b++) {                            \
                            f[b] += mt[i][j] * sv[j][b];                                  \
                        }                                                                 \
                    }                                                                     \
                    for (Py_ssize_t b = 0; b < kb_; b++) {                                \
                        tv[i][b] = f[b];                                                  \
                    }                                                                     \
                }                                                                         \
                memcpy(sv, tv, sizeof(sv));                                               \
            }                                                                             \
            for (Py_ssize_t i = 0; i < ns_; i++) {                                        \
                for (Py_ssize_t b = 0; b < kb; b++) {                                     \
                    state[(k0 + b) * ns_ + i] = sv[i][b];                                 \
                }                                                                         \
            }                                                                             \
        }                                                                                 \
    } while (0)

#define SENS_SWITCH()                                                                     \
    if (r <= 8) {                                                                         \
        switch (n) {                                                                      \
        case 1: SENS_LOOP4(1); break;                                                     \
        case 2: SENS_LOOP4(2); break;                                                     \
        case 3: SENS_LOOP4(3); break;                                                     \
        case 4: SENS_LOOP4(4); break;                                                     \
        case 5: SENS_LOOP4(5); break;                                                     \
        case 6: SENS_LOOP4(6); break;                                                     \
        case 7: SENS_LOOP4(7); break;                                                     \
        case 8: SENS_LOOP4(8); break;                                                     \
        default: SENS_LOOP(n); break;                                                     \
        }                                                                                 \
    } else {                                                                              \
        SENS_LOOP(n);                                                                     \
    }

PyDoc_STRVAR(sensitivity_doc,
"sensitivity(M, G, H, C, X, U, cols, S, s0, N, n, r, m, Q, K)\n"
"\n"
"Output sensitivities of K entries, written into columns cols of S (N, m, Q):\n"
"s_k(0) = s0[k], S[p, :, cols[k]] = C @ s_k(p),\n"
"s_k(p + 1) = M @ s_k(p) + G[k] @ X[p] + H[k] @ U[p].\n"
"M (n, n), G (K, n, n), H (K, n, r), C (m, n), X (N, n), U (N, r), s0 (K, n);\n"
"s0 is overwritten with s_k(N), the states a following segment starts from.\n"
"An all-zero G[k] or H[k] is skipped (B entries have no state term).");

VECTOR_CLONES static PyObject *
sensitivity(PyObject *self, PyObject *args)
{
    PyObject *om, *og, *oh, *oc, *ox, *ou, *ocols, *os, *os0;
    Py_ssize_t n_samp, n, r, m, q_all, n_ent;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOnnnnnn", &om, &og, &oh, &oc, &ox, &ou, &ocols, &os,
                          &os0, &n_samp, &n, &r, &m, &q_all, &n_ent)) {
        return NULL;
    }
    Py_buffer v[9];
    const int got = 9;
    PyObject *ret = NULL;
    if (n_samp < 0 || n < 0 || r < 0 || m < 0 || q_all < 0 || n_ent < 0) {
        PyErr_SetString(PyExc_ValueError, "sizes must be >= 0");
        return NULL;
    }
    const ArrayArg arg[9] = {
        {om, "M", 'd', 0, 0, MUL(n, n)}, {og, "G", 'd', 0, 0, MUL3(n_ent, n, n)},
        {oh, "H", 'd', 0, 0, MUL3(n_ent, n, r)}, {oc, "C", 'd', 0, 0, MUL(m, n)},
        {ox, "X", 'd', 0, 0, MUL(n_samp, n)}, {ou, "U", 'd', 0, 0, MUL(n_samp, r)},
        {ocols, "cols", 'q', 0, 0, n_ent}, {os, "S", 'd', 1, 0, MUL3(n_samp, m, q_all)},
        {os0, "s0", 'd', 1, 0, MUL(n_ent, n)}};
    if (get_buffers(arg, v, 9) != 0) {
        return NULL;
    }
    const double *M = (const double *)v[0].buf, *G = (const double *)v[1].buf;
    const double *H = (const double *)v[2].buf, *C = (const double *)v[3].buf;
    const double *X = (const double *)v[4].buf, *U = (const double *)v[5].buf;
    const int64_t *cols = (const int64_t *)v[6].buf;
    double *S = (double *)v[7].buf;
    double *state = (double *)v[8].buf;      /* per entry its state between chunks */
    for (Py_ssize_t k = 0; k < n_ent; k++) {
        if (cols[k] < 0 || cols[k] >= q_all) {
            PyErr_Format(PyExc_ValueError, "cols[%zd] = %lld is outside 0 .. %zd", k,
                         (long long)cols[k], q_all - 1);
            goto done;
        }
    }
    double *tmp_big = PyMem_Calloc((size_t)(2 * n + 1), sizeof(double));  /* large models */
    unsigned char *use = PyMem_Calloc((size_t)(2 * n_ent + 1), 1);
    if (tmp_big == NULL || use == NULL) {
        PyMem_Free(tmp_big);
        PyMem_Free(use);
        PyErr_NoMemory();
        goto done;
    }
    for (Py_ssize_t k = 0; k < n_ent; k++) {
        for (Py_ssize_t i = 0; i < n * n; i++) {
            use[2 * k] |= G[k * n * n + i] != 0.0;
        }
        for (Py_ssize_t i = 0; i < n * r; i++) {
            use[2 * k + 1] |= H[k * n * r + i] != 0.0;
        }
    }
    Py_BEGIN_ALLOW_THREADS
    SENS_SWITCH()
    Py_END_ALLOW_THREADS
    PyMem_Free(tmp_big);
    PyMem_Free(use);
    ret = Py_None;
    Py_INCREF(ret);
done:
    release_buffers(v, got);
    return ret;
}

PyDoc_STRVAR(terms_doc,
"terms(M, P, V, z0, C, D, U, Y, ow, G, H, cols, direct, A, b, N, n, r, m, Q, K, nv, settle)\n"
"\n"
"The least-squares sums A += S^T S, b += S^T e of one record's weighted sensitivity rows,\n"
"without keeping the rows. The nominal state runs x(0) = z0, x(p + 1) = M x(p) + P V[p]\n"
"(M (n, n), P (n, nv), V (N, nv)); e = Y - C x - D U (C (m, n), D (m, r), U (N, r),\n"
"Y (N, m)). The K entries' sensitivities are those of sensitivity() (G (K, n, n),\n"
"H (K, n, r), written into columns cols of a row of Q); direct (Q, 3) gives per column\n"
"(kind, row, col): kind 1 adds x[col] to output row, kind 2 adds U[col], 0 nothing.\n"
"Every output o of sample p is weighted by ow[o] and left out when p < settle or e is\n"
"not finite. A (Q, Q) and b (Q,) are added to.");

/*
 * The sums of a chunk's rows. Each row of sbuf holds the Q weighted sensitivities, then the
 * weighted residual, then zeros up to the row stride qs (even, so that for a small Q, a
 * compile-time constant here, a row is a whole number of vector registers): per column a of
 * the sensitivities one pass over the rows adds s_a [s, e] to row a of acc_a (Q x qs);
 * column Q of it is then b's entry.
 */
#define TERMS_STRIDE(Q) ((((Q) + 2) / 2) * 2)
#define TERMS_SUM(QQ, NR)                                                                 \
    do {                                                                                  \
        enum { qq_ = (QQ), w_ = TERMS_STRIDE(QQ) };                                       \
        const Py_ssize_t nr_ = (NR);                                                      \
        for (Py_ssize_t a_ = 0; a_ < qq_; a_++) {                                         \
            double acc_[w_];                                                              \
            for (Py_ssize_t c_ = 0; c_ < w_; c_++) {                                      \
                acc_[c_] = 0.0;                                                           \
            }                                                                             \
            for (Py_ssize_t i_ = 0; i_ < nr_; i_++) {                                     \
                const double *restrict s_ = sbuf + i_ * w_;                               \
                const double sa_ = s_[a_];                                                \
                for (Py_ssize_t c_ = 0; c_ < w_; c_++) {                                  \
                    acc_[c_] += sa_ * s_[c_];                                             \
                }                                                                         \
            }                                                                             \
            for (Py_ssize_t c_ = 0; c_ < w_; c_++) {                                      \
                acc_a[a_ * w_ + c_] += acc_[c_];                                          \
            }                                                                             \
        }                                                                                 \
    } while (0)

/* the same for any column count, the sums in memory */
#define TERMS_SUM_ANY(NR)                                                                 \
    do {                                                                                  \
        const Py_ssize_t nr_ = (NR);                                                      \
        for (Py_ssize_t i_ = 0; i_ < nr_; i_++) {                                         \
            const double *restrict s_ = sbuf + i_ * qs;                                   \
            for (Py_ssize_t a_ = 0; a_ < q_all; a_++) {                                   \
                double *restrict row_ = acc_a + a_ * qs;                                  \
                const double sa_ = s_[a_];                                                \
                for (Py_ssize_t c_ = 0; c_ <= q_all; c_++) {                              \
                    row_[c_] += sa_ * s_[c_];                                             \
                }                                                                         \
            }                                                                             \
        }                                                                                 \
    } while (0)

#define TERMS_SUM_SWITCH(NR)                                                              \
    switch (q_all) {                                                                      \
    case 1: TERMS_SUM(1, NR); break;                                                      \
    case 2: TERMS_SUM(2, NR); break;                                                      \
    case 3: TERMS_SUM(3, NR); break;                                                      \
    case 4: TERMS_SUM(4, NR); break;                                                      \
    case 5: TERMS_SUM(5, NR); break;                                                      \
    case 6: TERMS_SUM(6, NR); break;                                                      \
    case 7: TERMS_SUM(7, NR); break;                                                      \
    case 8: TERMS_SUM(8, NR); break;                                                      \
    default: TERMS_SUM_ANY(NR); break;                                                    \
    }

#define TERMS_CHUNK 256   /* samples whose rows are built, then summed, in cache */

VECTOR_CLONES static PyObject *
terms(PyObject *self, PyObject *args)
{
    PyObject *o[15];
    Py_ssize_t n_all, n, r, m, q_all, n_ent, nv, settle;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOOOOOOnnnnnnnn", &o[0], &o[1], &o[2], &o[3], &o[4],
                          &o[5], &o[6], &o[7], &o[8], &o[9], &o[10], &o[11], &o[12], &o[13],
                          &o[14], &n_all, &n, &r, &m, &q_all, &n_ent, &nv, &settle)) {
        return NULL;
    }
    Py_buffer v[15];
    const int got = 15;
    PyObject *ret = NULL;
    double *work = NULL;
    unsigned char *use = NULL;
    if (n_all < 0 || n < 1 || r < 0 || m < 0 || q_all < 0 || n_ent < 0 || nv < 0) {
        PyErr_SetString(PyExc_ValueError, "sizes must be >= 0 (n >= 1)");
        return NULL;
    }
    const ArrayArg arg[15] = {
        {o[0], "M", 'd', 0, 0, MUL(n, n)}, {o[1], "P", 'd', 0, 0, MUL(n, nv)},
        {o[2], "V", 'd', 0, 0, MUL(n_all, nv)}, {o[3], "z0", 'd', 0, 0, n},
        {o[4], "C", 'd', 0, 0, MUL(m, n)}, {o[5], "D", 'd', 0, 0, MUL(m, r)},
        {o[6], "U", 'd', 0, 0, MUL(n_all, r)}, {o[7], "Y", 'd', 0, 0, MUL(n_all, m)},
        {o[8], "ow", 'd', 0, 0, m}, {o[9], "G", 'd', 0, 0, MUL3(n_ent, n, n)},
        {o[10], "H", 'd', 0, 0, MUL3(n_ent, n, r)}, {o[11], "cols", 'q', 0, 0, n_ent},
        {o[12], "direct", 'q', 0, 0, MUL(3, q_all)}, {o[13], "A", 'd', 1, 0, MUL(q_all, q_all)},
        {o[14], "b", 'd', 1, 0, q_all}};
    if (get_buffers(arg, v, 15) != 0) {
        return NULL;
    }
    const double *M = (const double *)v[0].buf, *Pm = (const double *)v[1].buf;
    const double *Vall = (const double *)v[2].buf, *z0 = (const double *)v[3].buf;
    const double *C = (const double *)v[4].buf, *Dm = (const double *)v[5].buf;
    const double *Uall = (const double *)v[6].buf, *Y = (const double *)v[7].buf;
    const double *ow = (const double *)v[8].buf, *G = (const double *)v[9].buf;
    const double *H = (const double *)v[10].buf;
    const int64_t *cols = (const int64_t *)v[11].buf, *direct = (const int64_t *)v[12].buf;
    double *A = (double *)v[13].buf, *bv = (double *)v[14].buf;
    for (Py_ssize_t k = 0; k < n_ent; k++) {
        if (cols[k] < 0 || cols[k] >= q_all) {
            PyErr_Format(PyExc_ValueError, "cols[%zd] = %lld is outside 0 .. %zd", k,
                         (long long)cols[k], q_all - 1);
            goto done;
        }
    }
    for (Py_ssize_t q = 0; q < q_all; q++) {
        const int64_t kind = direct[3 * q], row = direct[3 * q + 1], col = direct[3 * q + 2];
        if (kind < 0 || kind > 2 || (kind && (row < 0 || row >= m || col < 0
                                             || col >= (kind == 1 ? n : r)))) {
            PyErr_Format(PyExc_ValueError, "direct[%zd] = (%lld, %lld, %lld) is not a C or D "
                         "entry of this model", q, (long long)kind, (long long)row,
                         (long long)col);
            goto done;
        }
    }
    /* per chunk: its nominal states, its rows; the entries' states; the big-model scratch;
     * the sums of this record (added to A and b at the end) */
    const Py_ssize_t ch = n_all < TERMS_CHUNK ? (n_all > 0 ? n_all : 1) : TERMS_CHUNK;
    const Py_ssize_t qs = TERMS_STRIDE(q_all);     /* row stride: Q entries, e, padding */
    const size_t n_work = (size_t)(ch * n + ch * m * qs + n_ent * n + 2 * n + 1 + 2 * n
                                   + q_all * qs);
    work = PyMem_Calloc(n_work, sizeof(double));
    use = PyMem_Calloc((size_t)(2 * n_ent + 1), 1);
    if (work == NULL || use == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    double *xbuf = work, *sbuf = xbuf + ch * n, *state = sbuf + ch * m * qs;
    double *tmp_big = state + n_ent * n, *xcur = tmp_big + 2 * n + 1, *xnext = xcur + n;
    double *acc_a = xnext + n;      /* (Q, qs): S^T S in its first Q columns, S^T e next */
    for (Py_ssize_t k = 0; k < n_ent; k++) {
        for (Py_ssize_t i = 0; i < n * n; i++) {
            use[2 * k] |= G[k * n * n + i] != 0.0;
        }
        for (Py_ssize_t i = 0; i < n * r; i++) {
            use[2 * k + 1] |= H[k * n * r + i] != 0.0;
        }
    }
    memcpy(xcur, z0, (size_t)n * sizeof(double));
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p0 = 0; p0 < n_all; p0 += ch) {
        const Py_ssize_t nb = n_all - p0 < ch ? n_all - p0 : ch;
        /* 1. the nominal states of the chunk: x(p + 1) = M x(p) + P v(p), forcing first */
        for (Py_ssize_t i = 0; i < nb; i++) {
            const double *vp = Vall + (p0 + i) * nv;
            memcpy(xbuf + i * n, xcur, (size_t)n * sizeof(double));
            for (Py_ssize_t a = 0; a < n; a++) {
                xnext[a] = dot_from(dot_from(0.0, Pm + a * nv, vp, nv), M + a * n, xcur, n);
            }
            memcpy(xcur, xnext, (size_t)n * sizeof(double));
        }
        /* 2. the rows of the chunk: the entries' sensitivities (as sensitivity() writes
         * them), then the C and D entries' direct terms */
        memset(sbuf, 0, (size_t)(nb * m * qs) * sizeof(double));
        {
            /* the names the loops use: rows of stride qs */
            const Py_ssize_t n_samp = nb, q_all = qs;
            const double *X = xbuf, *U = Uall + p0 * r;
            double *S = sbuf;
            SENS_SWITCH()
        }
        for (Py_ssize_t q = 0; q < q_all; q++) {
            const int64_t kind = direct[3 * q], row = direct[3 * q + 1];
            const int64_t col = direct[3 * q + 2];
            if (kind == 0) {
                continue;
            }
            for (Py_ssize_t i = 0; i < nb; i++) {
                sbuf[(i * m + row) * qs + q] += kind == 1 ? xbuf[i * n + col]
                                                             : Uall[(p0 + i) * r + col];
            }
        }
        /* 3. the weighted rows that have a residual (the others zero), summed */
        for (Py_ssize_t i = 0; i < nb; i++) {
            const Py_ssize_t p = p0 + i;
            const double *x = xbuf + i * n, *u = Uall + p * r;
            for (Py_ssize_t oo = 0; oo < m; oo++) {
                const double yn = dot_from(dot_from(0.0, C + oo * n, x, n), Dm + oo * r, u, r);
                const double e = Y[p * m + oo] - yn;
                double *s = sbuf + (i * m + oo) * qs;
                const double w = (p < settle || !isfinite(e)) ? 0.0 : ow[oo];
                s[q_all] = w == 0.0 ? 0.0 : w * e;
                for (Py_ssize_t a = 0; a < q_all; a++) {
                    s[a] = w == 0.0 ? 0.0 : w * s[a];
                }
            }
        }
        TERMS_SUM_SWITCH(nb * m);
    }
    Py_END_ALLOW_THREADS
    for (Py_ssize_t a = 0; a < q_all; a++) {
        for (Py_ssize_t c2 = 0; c2 < q_all; c2++) {
            /* the upper triangle's sums, so that A is exactly symmetric */
            A[a * q_all + c2] += c2 >= a ? acc_a[a * qs + c2] : acc_a[c2 * qs + a];
        }
        bv[a] += acc_a[a * qs + q_all];
    }
    ret = Py_None;
    Py_INCREF(ret);
done:
    PyMem_Free(work);
    PyMem_Free(use);
    release_buffers(v, got);
    return ret;
}


/* One field of plain decimal notation: [+-]digits[.digits][(e|E)[+-]digits], at least one
 * digit before the exponent. Returns its length, 0 for anything else. */
static Py_ssize_t
decimal_token(const char *p, const char *end)
{
    const char *q = p;
    int digits = 0;
    if (q < end && (*q == '+' || *q == '-')) {
        q++;
    }
    while (q < end && *q >= '0' && *q <= '9') {
        q++;
        digits++;
    }
    if (q < end && *q == '.') {
        q++;
        while (q < end && *q >= '0' && *q <= '9') {
            q++;
            digits++;
        }
    }
    if (!digits) {
        return 0;
    }
    if (q < end && (*q == 'e' || *q == 'E')) {
        const char *e = q + 1;
        if (e < end && (*e == '+' || *e == '-')) {
            e++;
        }
        const char *d0 = e;
        while (e < end && *e >= '0' && *e <= '9') {
            e++;
        }
        if (e == d0) {
            return 0;
        }
        q = e;
    }
    return q - p;
}

PyDoc_STRVAR(parse_csv_doc,
"parse_csv(data, ncols, out) -> rows\n"
"\n"
"Parse lines of ncols comma-separated numbers in plain decimal notation (spaces around a\n"
"field allowed; lines end with LF or CRLF; the last may lack it) into out (float64, C order,\n"
"at least rows * ncols values), correctly rounded as Python's float() does. Returns the\n"
"number of rows, or -(k + 1) when line k (0-based) is not such a line (an empty line, another\n"
"field count, a field that is not plain decimal: nan, inf, hex, digits with underscores, an\n"
"empty cell), or -(capacity + 1) when out holds fewer rows than there are lines.");

static PyObject *
parse_csv(PyObject *self, PyObject *args)
{
    Py_buffer data, out;
    Py_ssize_t ncols;
    if (!PyArg_ParseTuple(args, "y*nO", &data, &ncols, &self)) {
        return NULL;
    }
    if (get_buffer(self, &out, 1, 'd', "out") != 0) {
        PyBuffer_Release(&data);
        return NULL;
    }
    if (ncols < 1) {
        PyBuffer_Release(&data);
        PyBuffer_Release(&out);
        PyErr_SetString(PyExc_ValueError, "ncols must be >= 1");
        return NULL;
    }
    const char *p = (const char *)data.buf, *end = p + data.len;
    double *o = (double *)out.buf;
    const Py_ssize_t capacity = out.len / 8 / ncols;
    Py_ssize_t rows = 0, bad = -1;
    char tok[80];
    Py_BEGIN_ALLOW_THREADS
    while (p < end) {
        if (rows >= capacity) {
            bad = capacity;
            break;
        }
        for (Py_ssize_t c = 0; c < ncols; c++) {
            while (p < end && *p == ' ') {
                p++;
            }
            Py_ssize_t len = decimal_token(p, end);
            if (len == 0 || len >= (Py_ssize_t)sizeof(tok)) {
                bad = rows;
                goto stop;
            }
            memcpy(tok, p, (size_t)len);
            tok[len] = '\0';
            char *stop = NULL;
            double v = strtod(tok, &stop);
            if (stop != tok + len) {            /* a locale whose decimal point is not '.' */
                bad = rows;
                goto stop;
            }
            o[rows * ncols + c] = v;
            p += len;
            while (p < end && *p == ' ') {
                p++;
            }
            if (c + 1 < ncols) {
                if (p >= end || *p != ',') {
                    bad = rows;
                    goto stop;
                }
                p++;
            }
        }
        if (p < end && *p == '\r') {
            p++;
            if (p >= end || *p != '\n') {
                bad = rows;
                break;
            }
        }
        if (p < end) {
            if (*p != '\n') {
                bad = rows;
                break;
            }
            p++;
        }
        rows++;
    }
stop:
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&data);
    PyBuffer_Release(&out);
    return PyLong_FromSsize_t(bad >= 0 ? -(bad + 1) : rows);
}

static PyMethodDef methods[] = {
    {"recurse", recurse, METH_VARARGS, recurse_doc},
    {"sensitivity", sensitivity, METH_VARARGS, sensitivity_doc},
    {"terms", terms, METH_VARARGS, terms_doc},
    {"parse_csv", parse_csv, METH_VARARGS, parse_csv_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_kernels",
    "Compiled inner loops of the sensitivity recursions.", -1, methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__kernels(void)
{
    return PyModule_Create(&module);
}
