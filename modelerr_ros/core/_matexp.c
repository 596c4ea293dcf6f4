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
 * The zero-order-hold discretisation in C (modelerr_ros.core.expm, core.frechet and
 * LinearModel.discretize): the same algorithms as the NumPy functions there, step by step, so
 * the numbers are theirs to rounding (only the order of the sums in the products and the
 * solves differs).
 *
 * - balance: Osborne's balancing by powers of two, every index at once (expm.balance).
 * - expm: Al-Mohy and Higham's scaling and squaring (expm.expm: balanced, pade_structure,
 *   _pade, the squarings), for matrices that are not triangular. A triangular matrix takes
 *   the NumPy path's exact diagonal fix-ups at every squaring, so it is not handled here.
 * - pairs: the Frechet derivatives of the ZOH block (frechet.zoh_derivatives): Higham's 2005
 *   degree-13 Pade approximant of every pair [[X, E_j], [0, X]] with one scaling (from X's
 *   1-norm, each E_j brought to that norm by a power of two), the stack's products done
 *   block by block. The diagonal blocks are X's in every pair, so their powers,
 *   the LU factors of V - U and the squares are computed once; each pair adds only its
 *   off-diagonal block (the blocks below the diagonal are exact zeros that add nothing).
 * - zoh: all of LinearModel.discretize for a continuous model in one call.
 *
 * Each returns 0, or a positive code when the case is not one it handles (a triangular
 * matrix, a non-finite input or result, an exactly singular Pade denominator): the Python
 * caller then runs the NumPy path, which gives that case its own treatment.
 *
 * Arrays come in through the buffer protocol (C-contiguous float64, int64 for indices): no
 * NumPy headers are needed to build this module. The functions check that every buffer is
 * at least as long as the computation reads or writes; the arithmetic runs without the GIL.
 */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "_buffers.h"

#define MX_OK 0
#define MX_TRIANGULAR 1     /* triangular (or diagonal, or 1 x 1): the NumPy path */
#define MX_NONFINITE 2      /* a non-finite input or result */
#define MX_SINGULAR 3       /* a zero pivot in the Pade solve */
#define MX_NOMEM 4

/* ------------------------------------------------------------------ constants (core.expm) */

/* theta_m of Al-Mohy and Higham (expm.THETA) and log2(u / |c_(2m+1)|) (expm._LOG2_COEFF) */
static const double THETA3 = 1.495585217958292e-2, THETA5 = 2.539398330063230e-1,
                    THETA7 = 9.504178996162932e-1, THETA9 = 2.097847961257068e0,
                    THETA13 = 4.25;
static const double LOG2C3 = -36.378863886725355, LOG2C5 = -19.772227343145833,
                    LOG2C7 = -1.0050256926178327, LOG2C9 = 19.32471809893495,
                    LOG2C13 = 63.447004251763;
/* Higham's 2005 theta_13 (frechet.THETA_13), the pairs' single scaling */
static const double THETA13_2005 = 5.371920351148152;
/* the Pade coefficients b_0 .. b_m (expm._B) */
static const double PADE3[] = {120.0, 60.0, 12.0, 1.0};
static const double PADE5[] = {30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0};
static const double PADE7[] = {17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0,
                               56.0, 1.0};
static const double PADE9[] = {17643225600.0, 8821612800.0, 2075673600.0, 302702400.0,
                               30270240.0, 2162160.0, 110880.0, 3960.0, 90.0, 1.0};
static const double PADE13[] = {64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
                                1187353796428800.0, 129060195264000.0, 10559470521600.0,
                                670442572800.0, 33522128640.0, 1323241920.0, 40840800.0,
                                960960.0, 16380.0, 182.0, 1.0};
#define BALANCE_SWEEPS 4

/* ------------------------------------------------------------------ dense helpers */

/*
 * The products are written once (matmul_n, matmul2_n) and instantiated for the small sizes
 * with n a constant (SMALL_CASES), so that the compiler unrolls and vectorises the rows: the
 * same operations in the same order as the general loop.
 */
#define SMALL_CASES(CALL) \
    switch (n) { \
    case 2: CALL(2); return; case 3: CALL(3); return; case 4: CALL(4); return; \
    case 5: CALL(5); return; case 6: CALL(6); return; case 7: CALL(7); return; \
    case 8: CALL(8); return; case 9: CALL(9); return; case 10: CALL(10); return; \
    case 11: CALL(11); return; case 12: CALL(12); return; default: CALL(n); return; \
    }

/* c = a b, all n x n row-major; c must not alias a or b */
static inline __attribute__((always_inline)) void
matmul_n(const double *restrict a, const double *restrict b, double *restrict c, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        double *ci = c + i * n;
        for (Py_ssize_t j = 0; j < n; j++) {
            ci[j] = 0.0;
        }
        for (Py_ssize_t l = 0; l < n; l++) {
            const double ail = a[i * n + l];
            if (ail == 0.0) {
                continue;       /* an exact zero adds nothing (the blocks' zero rows) */
            }
            const double *bl = b + l * n;
            for (Py_ssize_t j = 0; j < n; j++) {
                ci[j] += ail * bl[j];
            }
        }
    }
}

static void
matmul(const double *restrict a, const double *restrict b, double *restrict c, Py_ssize_t n)
{
#define MATMUL_CALL(N) matmul_n(a, b, c, N)
    SMALL_CASES(MATMUL_CALL)
#undef MATMUL_CALL
}

/* c = a1 b1 + a2 b2 (the off-diagonal block of a product of block triangular matrices) */
static inline __attribute__((always_inline)) void
matmul2_n(const double *restrict a1, const double *restrict b1, const double *restrict a2,
          const double *restrict b2, double *restrict c, Py_ssize_t n)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        double *ci = c + i * n;
        for (Py_ssize_t j = 0; j < n; j++) {
            ci[j] = 0.0;
        }
        for (Py_ssize_t l = 0; l < n; l++) {
            const double x1 = a1[i * n + l], x2 = a2[i * n + l];
            const double *r1 = b1 + l * n, *r2 = b2 + l * n;
            if (x2 == 0.0) {
                if (x1 != 0.0) {
                    for (Py_ssize_t j = 0; j < n; j++) {
                        ci[j] += x1 * r1[j];
                    }
                }
                continue;
            }
            if (x1 == 0.0) {
                for (Py_ssize_t j = 0; j < n; j++) {
                    ci[j] += x2 * r2[j];
                }
                continue;
            }
            for (Py_ssize_t j = 0; j < n; j++) {
                ci[j] += x1 * r1[j] + x2 * r2[j];
            }
        }
    }
}

static void
matmul2(const double *restrict a1, const double *restrict b1, const double *restrict a2,
        const double *restrict b2, double *restrict c, Py_ssize_t n)
{
#define MATMUL2_CALL(N) matmul2_n(a1, b1, a2, b2, c, N)
    SMALL_CASES(MATMUL2_CALL)
#undef MATMUL2_CALL
}

/* the 1-norm (largest absolute column sum; each column summed over the rows in order) */
static double
norm1(const double *a, Py_ssize_t n)
{
    double best = 0.0;
    for (Py_ssize_t j = 0; j < n; j++) {
        double s = 0.0;
        for (Py_ssize_t i = 0; i < n; i++) {
            s += fabs(a[i * n + j]);
        }
        if (s > best) {
            best = s;
        }
    }
    return best;
}

/* LU factors with partial pivoting in place (as LAPACK getrf: the first largest pivot) */
static int
lu_factor(double *a, Py_ssize_t n, Py_ssize_t *piv)
{
    for (Py_ssize_t j = 0; j < n; j++) {
        Py_ssize_t p = j;
        double best = fabs(a[j * n + j]);
        for (Py_ssize_t i = j + 1; i < n; i++) {
            if (fabs(a[i * n + j]) > best) {
                best = fabs(a[i * n + j]);
                p = i;
            }
        }
        piv[j] = p;
        if (best == 0.0) {
            return MX_SINGULAR;
        }
        if (p != j) {
            for (Py_ssize_t l = 0; l < n; l++) {
                double t = a[j * n + l];
                a[j * n + l] = a[p * n + l];
                a[p * n + l] = t;
            }
        }
        const double inv = 1.0 / a[j * n + j];
        for (Py_ssize_t i = j + 1; i < n; i++) {
            const double f = a[i * n + j] * inv;
            a[i * n + j] = f;
            if (f != 0.0) {
                for (Py_ssize_t l = j + 1; l < n; l++) {
                    a[i * n + l] -= f * a[j * n + l];
                }
            }
        }
    }
    return MX_OK;
}

/* x <- (LU)^-1 x for an n x n right-hand side, from lu_factor's factors */
static void
lu_solve(const double *lu, const Py_ssize_t *piv, double *x, Py_ssize_t n)
{
    for (Py_ssize_t j = 0; j < n; j++) {                  /* the row swaps */
        if (piv[j] != j) {
            for (Py_ssize_t l = 0; l < n; l++) {
                double t = x[j * n + l];
                x[j * n + l] = x[piv[j] * n + l];
                x[piv[j] * n + l] = t;
            }
        }
    }
    for (Py_ssize_t i = 1; i < n; i++) {                  /* L (unit diagonal) */
        for (Py_ssize_t l = 0; l < i; l++) {
            const double f = lu[i * n + l];
            if (f != 0.0) {
                for (Py_ssize_t c = 0; c < n; c++) {
                    x[i * n + c] -= f * x[l * n + c];
                }
            }
        }
    }
    for (Py_ssize_t i = n - 1; i >= 0; i--) {             /* U */
        for (Py_ssize_t l = i + 1; l < n; l++) {
            const double f = lu[i * n + l];
            if (f != 0.0) {
                for (Py_ssize_t c = 0; c < n; c++) {
                    x[i * n + c] -= f * x[l * n + c];
                }
            }
        }
        const double inv = 1.0 / lu[i * n + i];
        for (Py_ssize_t c = 0; c < n; c++) {
            x[i * n + c] *= inv;
        }
    }
}

static int
all_finite(const double *a, Py_ssize_t len)
{
    for (Py_ssize_t i = 0; i < len; i++) {
        if (!isfinite(a[i])) {
            return 0;
        }
    }
    return 1;
}

/* ------------------------------------------------------------------ balance (expm.balance) */

/*
 * e (n) <- the balancing exponents of a; work: n * n + 3 n. The sums run over the rows and
 * columns in order (numpy sums a long row pairwise): they can differ in the last bit, which
 * moves an exponent only at an exact tie of rint or of the 5 % test, and any exponents give
 * the same exponential (the similarity is exact).
 */
static void
balance_core(const double *a, Py_ssize_t n, double *e, double *work)
{
    double *off = work, *c = work + n * n, *r = c + n, *k = r + n;
    for (Py_ssize_t i = 0; i < n * n; i++) {
        off[i] = fabs(a[i]);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        off[i * n + i] = 0.0;
        e[i] = 0.0;
    }
    for (int sweep = 0; sweep < BALANCE_SWEEPS; sweep++) {
        /* the off-diagonal column and row sums */
        for (Py_ssize_t j = 0; j < n; j++) {
            c[j] = 0.0;
            r[j] = 0.0;
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            for (Py_ssize_t j = 0; j < n; j++) {
                c[j] += off[i * n + j];
                r[i] += off[i * n + j];
            }
        }
        /* half of the balancing exponent (an empty row or column: inf or nan, stays);
           kept only when it lowers the index's row + column sum by 5 % */
        int any = 0;
        for (Py_ssize_t i = 0; i < n; i++) {
            double ki = rint(0.25 * log2(r[i] / c[i]));
            if (!isfinite(ki)) {
                ki = 0.0;
            }
            const double f = exp2(ki);
            if (c[i] * f + r[i] / f >= 0.95 * (c[i] + r[i])) {
                ki = 0.0;
            }
            k[i] = ki;
            any |= ki != 0.0;
        }
        if (!any) {
            break;
        }
        /* the similarity by f = 2^k: off_ij *= f_j / f_i (exact) */
        for (Py_ssize_t i = 0; i < n; i++) {
            e[i] += k[i];
            k[i] = exp2(k[i]);
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            for (Py_ssize_t j = 0; j < n; j++) {
                off[i * n + j] *= k[j] / k[i];
            }
        }
    }
}

/* ------------------------------------------------------------------ expm (core.expm) */

/* the 1-norms of powers of |A| by products of a row vector (expm._AbsPowers) */
typedef struct {
    Py_ssize_t n;
    const double *absa;
    double *abs4, *v, *tmp;
    int abs4_state;            /* 0: not computed yet, 1: computed, -1: not used (norm > 1e60) */
    int power;
    double log2, shift;
} AbsPowers;

/* v <- v m (a row vector times n x n) */
static void
vecmat(double *v, const double *m, double *tmp, Py_ssize_t n)
{
    for (Py_ssize_t j = 0; j < n; j++) {
        tmp[j] = 0.0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double vi = v[i];
        for (Py_ssize_t j = 0; j < n; j++) {
            tmp[j] += vi * m[i * n + j];
        }
    }
    memcpy(v, tmp, (size_t)n * sizeof(double));
}

/* log2 of the 1-norm of |2^-s A|^power (-inf when it is 0); work for abs4: n * n */
static double
ap_log2_norm(AbsPowers *p, int power, double *work)
{
    const Py_ssize_t n = p->n;
    while (p->power < power && p->log2 > -INFINITY) {
        if (power - p->power >= 4 && p->abs4_state >= 0) {
            if (p->abs4_state == 0) {
                matmul(p->absa, p->absa, work, n);
                matmul(work, work, p->abs4, n);
                p->abs4_state = 1;
            }
            vecmat(p->v, p->abs4, p->tmp, n);
            p->power += 4;
        }
        else {
            vecmat(p->v, p->absa, p->tmp, n);
            p->power += 1;
        }
        double top = 0.0;
        for (Py_ssize_t j = 0; j < n; j++) {
            if (p->v[j] > top) {
                top = p->v[j];
            }
        }
        if (top == 0.0) {
            p->log2 = -INFINITY;
            break;
        }
        for (Py_ssize_t j = 0; j < n; j++) {
            p->v[j] /= top;
        }
        p->log2 += log2(top);
    }
    return p->log2 - p->shift * power;
}

/* the extra squarings the error bound of degree m asks for (expm._ell) */
static int
ell(AbsPowers *p, int m, double log2c, double log2_norm_a, double *work)
{
    const double log2_alpha = ap_log2_norm(p, 2 * m + 1, work) - log2_norm_a - log2c;
    if (log2_alpha == -INFINITY) {
        return 0;
    }
    const double q = ceil(log2_alpha / (2 * m));
    return q > 0.0 ? (int)q : 0;
}

/* out = sum_k coef[k] * mats[k] (+ c0 on the diagonal), the terms added left to right */
static void
lincomb(double *out, Py_ssize_t n, double c0, int terms, const double *coef,
        const double *const *mats)
{
    for (Py_ssize_t i = 0; i < n * n; i++) {
        double acc = coef[0] * mats[0][i];
        for (int t = 1; t < terms; t++) {
            acc = acc + coef[t] * mats[t][i];
        }
        out[i] = acc;
    }
    if (c0 != 0.0) {
        for (Py_ssize_t i = 0; i < n; i++) {
            out[i * n + i] += c0;
        }
    }
}

/*
 * out <- exp(a) for a non-triangular a (expm.expm). scaling: balancing exponents, or NULL to
 * compute them (expm.balance). Returns MX_OK or a code for the NumPy path.
 */
static int
expm_core(const double *a_in, Py_ssize_t n, const double *scaling, double *out)
{
    const Py_ssize_t nn = n * n;
    if (!all_finite(a_in, nn) || (scaling && !all_finite(scaling, n))) {
        return MX_NONFINITE;
    }
    /* step 0: a triangular matrix (diagonal, 1 x 1 included) is the NumPy path's */
    int upper = 1, lower = 1;
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = 0; j < n; j++) {
            if (a_in[i * n + j] != 0.0) {
                if (i > j) {
                    upper = 0;
                }
                else if (i < j) {
                    lower = 0;
                }
            }
        }
    }
    if (upper || lower) {
        return MX_TRIANGULAR;
    }
    /* 12 matrices, 3 vectors, the pivots */
    double *mem = malloc(sizeof(double) * (size_t)(12 * nn + 3 * n) + sizeof(Py_ssize_t) * n);
    if (!mem) {
        return MX_NOMEM;
    }
    double *a = mem, *A2 = a + nn, *A4 = A2 + nn, *A6 = A4 + nn, *A8 = A6 + nn,
           *absa = A8 + nn, *abs4 = absa + nn, *W = abs4 + nn, *U = W + nn, *V = U + nn,
           *R = V + nn, *T = R + nn, *e = T + nn, *v = e + n, *tmp = v + n;
    Py_ssize_t *piv = (Py_ssize_t *)(tmp + n);
    int code = MX_OK;

    /* step 1: balancing (expm.balanced): D^-1 a D, kept when its 1-norm is smaller */
    if (scaling) {
        memcpy(e, scaling, (size_t)n * sizeof(double));
    }
    else {
        balance_core(a_in, n, e, W);           /* n * n + 3 n: W and U's start, unused yet */
    }
    int balanced = 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        balanced |= e[i] != 0.0;
    }
    if (balanced) {
        for (Py_ssize_t i = 0; i < n; i++) {
            for (Py_ssize_t j = 0; j < n; j++) {
                a[i * n + j] = a_in[i * n + j] * (exp2(e[j]) * exp2(-e[i]));
            }
        }
        balanced = norm1(a, n) < norm1(a_in, n);
    }
    if (!balanced) {
        memcpy(a, a_in, (size_t)nn * sizeof(double));
    }

    /* step 2: the degree m and the squarings s (expm.pade_structure) */
    int m, s = 0;
    const double norm_a = norm1(a, n);
    const double log2_norm_a = log2(norm_a);
    for (Py_ssize_t i = 0; i < nn; i++) {
        absa[i] = fabs(a[i]);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        v[i] = 1.0;
    }
    AbsPowers p = {n, absa, abs4, v, tmp, norm_a > 1e60 ? -1 : 0, 0, 0.0, 0.0};
    matmul(a, a, A2, n);
    matmul(A2, A2, A4, n);
    matmul(A4, A2, A6, n);
    const double d4 = pow(norm1(A4, n), 0.25), d6 = pow(norm1(A6, n), 1.0 / 6.0);
    const double eta1 = d4 > d6 ? d4 : d6;
    if (eta1 < THETA3 && ell(&p, 3, LOG2C3, log2_norm_a, W) == 0) {
        m = 3;
    }
    else if (eta1 < THETA5 && ell(&p, 5, LOG2C5, log2_norm_a, W) == 0) {
        m = 5;
    }
    else {
        matmul(A4, A4, A8, n);
        const double d8 = pow(norm1(A8, n), 0.125);
        const double eta3 = d6 > d8 ? d6 : d8;
        if (eta3 < THETA7 && ell(&p, 7, LOG2C7, log2_norm_a, W) == 0) {
            m = 7;
        }
        else if (eta3 < THETA9 && ell(&p, 9, LOG2C9, log2_norm_a, W) == 0) {
            m = 9;
        }
        else {
            m = 13;
            matmul(A6, A4, W, n);
            const double d10 = pow(norm1(W, n), 0.1);
            const double m810 = d8 > d10 ? d8 : d10;
            const double eta5 = eta3 < m810 ? eta3 : m810;
            if (!isfinite(eta5)) {
                code = MX_NONFINITE;           /* the powers overflow: numpy's own error */
                goto done;
            }
            if (eta5 != 0.0) {
                const double q = ceil(log2(eta5 / THETA13));
                s = q > 0.0 ? (int)q : 0;
            }
            p.shift = (double)s;
            s += ell(&p, 13, LOG2C13, log2_norm_a - s, W);
            if (s) {
                const double f2 = ldexp(1.0, -2 * s), f4 = ldexp(1.0, -4 * s),
                             f6 = ldexp(1.0, -6 * s), f1 = ldexp(1.0, -s);
                for (Py_ssize_t i = 0; i < nn; i++) {
                    A2[i] *= f2;
                    A4[i] *= f4;
                    A6[i] *= f6;
                    a[i] *= f1;
                }
            }
        }
    }

    /* step 3: the Pade approximant r_m = I + 2 (V - U)^-1 U (expm._pade) */
    if (m == 13) {
        const double *b = PADE13;
        const double *mats[] = {A6, A4, A2};
        const double cu[] = {b[13], b[11], b[9]}, cv[] = {b[12], b[10], b[8]};
        const double cu2[] = {1.0, b[7], b[5], b[3]}, cv2[] = {1.0, b[6], b[4], b[2]};
        lincomb(T, n, 0.0, 3, cu, mats);
        matmul(A6, T, W, n);                                   /* inner_u */
        const double *mu[] = {W, A6, A4, A2};
        lincomb(T, n, b[1], 4, cu2, mu);
        matmul(a, T, U, n);
        lincomb(T, n, 0.0, 3, cv, mats);
        matmul(A6, T, W, n);
        const double *mv[] = {W, A6, A4, A2};
        lincomb(V, n, b[0], 4, cv2, mv);
    }
    else {
        const double *b = m == 3 ? PADE3 : m == 5 ? PADE5 : m == 7 ? PADE7 : PADE9;
        const double *pw[] = {A2, A4, A6, A8};
        for (Py_ssize_t i = 0; i < nn; i++) {
            T[i] = 0.0;
            V[i] = 0.0;
        }
        for (Py_ssize_t i = 0; i < n; i++) {
            T[i * n + i] = b[1];
            V[i * n + i] = b[0];
        }
        for (int k = 2; k <= m; k += 2) {
            const double *pk = pw[k / 2 - 1];
            for (Py_ssize_t i = 0; i < nn; i++) {
                T[i] = T[i] + b[k + 1] * pk[i];
                V[i] = V[i] + b[k] * pk[i];
            }
        }
        matmul(a, T, U, n);
    }
    for (Py_ssize_t i = 0; i < nn; i++) {
        W[i] = V[i] - U[i];
        R[i] = U[i];
    }
    code = lu_factor(W, n, piv);
    if (code != MX_OK) {
        goto done;
    }
    lu_solve(W, piv, R, n);
    for (Py_ssize_t i = 0; i < nn; i++) {
        R[i] = 2.0 * R[i];
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        R[i * n + i] += 1.0;
    }

    /* step 4: s squarings */
    for (int i = 0; i < s; i++) {
        matmul(R, R, T, n);
        double *t = R;
        R = T;
        T = t;
    }

    /* step 5: undo the balancing, D R D^-1, into T (free after the squarings); out is
       written only with a finite result (otherwise it is left as it was) */
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = 0; j < n; j++) {
            T[i * n + j] = balanced ? R[i * n + j] * (exp2(e[i]) * exp2(-e[j]))
                                    : R[i * n + j];
        }
    }
    if (all_finite(T, nn)) {
        memcpy(out, T, (size_t)nn * sizeof(double));
    }
    else {
        code = MX_NONFINITE;
    }
done:
    free(mem);
    return code;
}

/* ------------------------------------------------------------------ pairs (core.frechet) */

/* the column of E_j's entry in the pair's off-diagonal block (entries checked by the caller) */
static Py_ssize_t
entry_col(const int64_t *entries, Py_ssize_t q, Py_ssize_t n)
{
    return entries[3 * q] == 0 ? (Py_ssize_t)entries[3 * q + 2]
                               : n + (Py_ssize_t)entries[3 * q + 2];
}

/*
 * The power p of two that brings |value| 2^p to a quarter to a half of norm
 * (frechet._direction_shift): with norm in [2^(e - 1), 2^e), |value| 2^p is in
 * [2^(e - 2), 2^(e - 1)) (e = 1 when norm is 0); 0 for a zero or non-finite value.
 */
static int
direction_shift(double value, double norm)
{
    if (value == 0.0 || !isfinite(value)) {
        return 0;
    }
    int ev, en = 1;
    frexp(value, &ev);
    if (norm > 0.0 && isfinite(norm)) {
        frexp(norm, &en);
    }
    return en - ev - 1;
}

/*
 * G (k, n, n), H (k, n, r) <- the derivatives of (Ad, Bd) for k A or B entries
 * (frechet.zoh_derivatives; sc: its scaling, n + r powers of two, or NULL for none).
 * entries: k triples (kind 0 = A or 1 = B, row, col).
 */
static int
pairs_core(const double *Am, const double *Bm, double dt, Py_ssize_t n, Py_ssize_t r,
           const double *sc_in, const int64_t *entries, Py_ssize_t k, double *G, double *H)
{
    const Py_ssize_t d = n + r, dd = d * d;
    if (!isfinite(dt) || !all_finite(Am, n * n) || !all_finite(Bm, n * r)
            || (sc_in && !all_finite(sc_in, d))) {
        return MX_NONFINITE;
    }
    /* shared: sc, 13 diagonal blocks; per pair: 9 off-diagonal blocks; the pivots */
    double *mem = malloc(sizeof(double) * (size_t)(d + 22 * dd) + sizeof(Py_ssize_t) * d);
    double *sq = NULL;
    if (!mem) {
        return MX_NOMEM;
    }
    double *sc = mem, *X = sc + d, *X2 = X + dd, *X4 = X2 + dd, *X6 = X4 + dd,
           *PIu = X6 + dd, *PSu = PIu + dd, *PIv = PSu + dd, *PU = PIv + dd, *PV = PU + dd,
           *M = PV + dd, *R1 = M + dd, *T1 = R1 + dd, *T2 = T1 + dd,
           *Q = T2 + dd, *Q2 = Q + dd, *Q4 = Q2 + dd, *Q6 = Q4 + dd, *QI = Q6 + dd,
           *QS = QI + dd, *QU = QS + dd, *QV = QU + dd, *Qr = QV + dd;
    Py_ssize_t *piv = (Py_ssize_t *)(Qr + dd);
    int code = MX_OK;

    /* step 1: X = [[A, B], [0, 0]] dt balanced, X_ij / sc_i * sc_j (every pair's diagonal) */
    for (Py_ssize_t i = 0; i < d; i++) {
        sc[i] = sc_in ? sc_in[i] : 1.0;
    }
    for (Py_ssize_t i = 0; i < dd; i++) {
        X[i] = 0.0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = 0; j < n; j++) {
            X[i * d + j] = Am[i * n + j] * dt / sc[i] * sc[j];
        }
        for (Py_ssize_t j = 0; j < r; j++) {
            X[i * d + n + j] = Bm[i * r + j] * dt / sc[i] * sc[n + j];
        }
    }

    /* step 2: one scaling 2^-s for the stack (frechet.expm_batch) from X's 1-norm alone: the
       error of the Pade approximant's Frechet derivative is X's, whatever the size of E_j
       (each E_j is brought to a quarter to a half of that norm by a power of two in step 4,
       frechet._direction_shift) */
    const double norm = norm1(X, d);
    if (!all_finite(X, dd) || !isfinite(norm)) {
        code = MX_NONFINITE;
        goto done;
    }
    int s = 0;
    if (norm > THETA13_2005) {
        const double qs = ceil(log2(norm / THETA13_2005));
        s = qs > 0.0 ? (int)qs : 0;
    }
    const double f = ldexp(1.0, -s);
    for (Py_ssize_t i = 0; i < dd; i++) {
        X[i] *= f;
    }

    /* step 3: the diagonal blocks, shared by every pair: X^2, X^4, X^6; U and V's inner
       sums and U's outer sum (kept for the off-diagonal blocks); M = V - U (LU);
       R1 = M^-1 (V + U) and its squares R1^(2^i) */
    const double *b = PADE13;
    const double cu[] = {b[13], b[11], b[9]}, cv[] = {b[12], b[10], b[8]};
    const double cu2[] = {1.0, b[7], b[5], b[3]}, cv2[] = {1.0, b[6], b[4], b[2]};
    matmul(X, X, X2, d);
    matmul(X2, X2, X4, d);
    matmul(X4, X2, X6, d);
    const double *px[] = {X6, X4, X2};
    lincomb(PIu, d, 0.0, 3, cu, px);
    matmul(X6, PIu, T1, d);
    const double *pxu[] = {T1, X6, X4, X2};
    lincomb(PSu, d, b[1], 4, cu2, pxu);
    matmul(X, PSu, PU, d);
    lincomb(PIv, d, 0.0, 3, cv, px);
    matmul(X6, PIv, T1, d);
    const double *pxv[] = {T1, X6, X4, X2};
    lincomb(PV, d, b[0], 4, cv2, pxv);
    for (Py_ssize_t i = 0; i < dd; i++) {
        M[i] = PV[i] - PU[i];
        R1[i] = PV[i] + PU[i];
    }
    code = lu_factor(M, d, piv);
    if (code != MX_OK) {
        goto done;
    }
    lu_solve(M, piv, R1, d);
    if (s > 0) {
        sq = malloc(sizeof(double) * (size_t)s * (size_t)dd);
        if (!sq) {
            code = MX_NOMEM;
            goto done;
        }
        memcpy(sq, R1, (size_t)dd * sizeof(double));
        for (int i = 1; i < s; i++) {
            matmul(sq + (i - 1) * dd, sq + (i - 1) * dd, sq + i * dd, d);
        }
    }

    /* step 4: per pair its off-diagonal blocks, by (P1, Q1)(P2, Q2) = (P1 P2, P1 Q2 + Q1 P2)
       for the products of [[P, Q], [0, P]]; the identity adds to the diagonal blocks only */
    for (Py_ssize_t q = 0; q < k; q++) {
        const Py_ssize_t row = (Py_ssize_t)entries[3 * q + 1], c = entry_col(entries, q, n);
        for (Py_ssize_t i = 0; i < dd; i++) {
            Q[i] = 0.0;
        }
        /* E_j times 2^p (exact; the derivative is linear in E_j), divided out at the end */
        const double ej = dt / sc[row] * sc[c];
        const int p = direction_shift(ej, norm);
        Q[row * d + c] = ldexp(ej, p) * f;
        /* 2^-p as a factor where it is a normal number (the product is then ldexp's, both
           rounded once), ldexp itself beyond */
        const int by_factor = p >= -1000 && p <= 1000;
        const double unshift = ldexp(1.0, -p);
        /* the powers: A2 = A A, A4 = A2 A2, A6 = A4 A2 */
        matmul2(X, Q, Q, X, Q2, d);
        matmul2(X2, Q2, Q2, X2, Q4, d);
        matmul2(X4, Q2, Q4, X2, Q6, d);
        /* U = A (A6 (b13 A6 + b11 A4 + b9 A2) + b7 A6 + b5 A4 + b3 A2 + b1 I) */
        const double *pq[] = {Q6, Q4, Q2};
        lincomb(QI, d, 0.0, 3, cu, pq);
        matmul2(X6, QI, Q6, PIu, T1, d);
        const double *pqu[] = {T1, Q6, Q4, Q2};
        lincomb(QS, d, 0.0, 4, cu2, pqu);
        matmul2(X, QS, Q, PSu, QU, d);
        /* V = A6 (b12 A6 + b10 A4 + b8 A2) + b6 A6 + b4 A4 + b2 A2 + b0 I */
        lincomb(QI, d, 0.0, 3, cv, pq);
        matmul2(X6, QI, Q6, PIv, T1, d);
        const double *pqv[] = {T1, Q6, Q4, Q2};
        lincomb(QV, d, 0.0, 4, cv2, pqv);
        /* (V - U) R = V + U, block by block: M R2 = (QV + QU) - (QV - QU) R1 */
        for (Py_ssize_t i = 0; i < dd; i++) {
            T2[i] = QV[i] - QU[i];
        }
        matmul(T2, R1, T1, d);
        for (Py_ssize_t i = 0; i < dd; i++) {
            Qr[i] = (QV[i] + QU[i]) - T1[i];
        }
        lu_solve(M, piv, Qr, d);
        /* s squarings: R2 <- R1_i R2 + R2 R1_i, R1_i = R1^(2^i) */
        for (int i = 0; i < s; i++) {
            matmul2(sq + i * dd, Qr, Qr, sq + i * dd, T1, d);
            memcpy(Qr, T1, (size_t)dd * sizeof(double));
        }
        /* undo the balancing, L_ij * sc_i / sc_j, and E_j's 2^p; split into G and H */
        for (Py_ssize_t i = 0; i < n; i++) {
            for (Py_ssize_t j = 0; j < n; j++) {
                const double g = Qr[i * d + j] * sc[i] / sc[j];
                G[(q * n + i) * n + j] = by_factor ? g * unshift : ldexp(g, -p);
            }
            for (Py_ssize_t j = 0; j < r; j++) {
                const double h = Qr[i * d + n + j] * sc[i] / sc[n + j];
                H[(q * n + i) * r + j] = by_factor ? h * unshift : ldexp(h, -p);
            }
        }
    }
    if (!all_finite(G, k * n * n) || !all_finite(H, k * n * r)) {
        code = MX_NONFINITE;
    }
done:
    free(sq);
    free(mem);
    return code;
}

/* ------------------------------------------------------------------ zoh (LinearModel) */

/*
 * LinearModel.discretize for a continuous model: exp of the balanced ZOH block
 * [[A, I, B], [0, 0, 0], [0, 0, 0]] dt gives Ad, BId, Bd; the pairs, balanced by the
 * states' and inputs' exponents of that block, give G and H.
 */
static int
zoh_core(const double *Am, const double *Bm, double dt, Py_ssize_t n, Py_ssize_t r,
         const int64_t *entries, Py_ssize_t k, double *Ad, double *BId, double *Bd,
         double *G, double *H)
{
    const Py_ssize_t m = 2 * n + r, mm = m * m;
    /* E doubles as balance_core's work (m * m + 3 m) before expm_core writes it */
    double *mem = malloc(sizeof(double) * (size_t)(2 * mm + 5 * m));
    if (!mem) {
        return MX_NOMEM;
    }
    double *big = mem, *E = big + mm, *e = E + mm + 3 * m, *sc = e + m;
    for (Py_ssize_t i = 0; i < mm; i++) {
        big[i] = 0.0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        for (Py_ssize_t j = 0; j < n; j++) {
            big[i * m + j] = Am[i * n + j] * dt;
        }
        big[i * m + n + i] = 1.0 * dt;
        for (Py_ssize_t j = 0; j < r; j++) {
            big[i * m + 2 * n + j] = Bm[i * r + j] * dt;
        }
    }
    int code = all_finite(big, mm) ? MX_OK : MX_NONFINITE;
    if (code == MX_OK) {
        balance_core(big, m, e, E);
        code = expm_core(big, m, e, E);
    }
    if (code == MX_OK) {
        for (Py_ssize_t i = 0; i < n; i++) {
            for (Py_ssize_t j = 0; j < n; j++) {
                Ad[i * n + j] = E[i * m + j];
                BId[i * n + j] = E[i * m + n + j];
            }
            for (Py_ssize_t j = 0; j < r; j++) {
                Bd[i * r + j] = E[i * m + 2 * n + j];
            }
        }
        if (k > 0) {
            for (Py_ssize_t i = 0; i < n; i++) {
                sc[i] = exp2(e[i]);
            }
            for (Py_ssize_t j = 0; j < r; j++) {
                sc[n + j] = exp2(e[2 * n + j]);
            }
            code = pairs_core(Am, Bm, dt, n, r, sc, entries, k, G, H);
        }
    }
    free(mem);
    return code;
}

/* ------------------------------------------------------------------ Python wrappers */

static int
check_entries(Py_buffer *view, Py_ssize_t k, Py_ssize_t n, Py_ssize_t r)
{
    const Py_ssize_t need = MUL(3, k);
    if (need == TOO_LARGE) {
        PyErr_SetString(PyExc_ValueError,
                        "entries: the sizes given make more values than an array can hold");
        return -1;
    }
    if (check_len(view, need, "entries") != 0) {
        return -1;
    }
    const int64_t *ent = (const int64_t *)view->buf;
    for (Py_ssize_t q = 0; q < k; q++) {
        const int64_t kind = ent[3 * q], row = ent[3 * q + 1], col = ent[3 * q + 2];
        if (kind != 0 && kind != 1) {
            PyErr_Format(PyExc_ValueError, "entries[%zd]: kind %lld is not 0 (A) or 1 (B)", q,
                         (long long)kind);
            return -1;
        }
        if (row < 0 || row >= n || col < 0 || col >= (kind == 0 ? n : r)) {
            PyErr_Format(PyExc_ValueError,
                         "entries[%zd]: (%lld, %lld) is outside %s (%zd x %zd)", q,
                         (long long)row, (long long)col, kind == 0 ? "A" : "B", n,
                         kind == 0 ? n : r);
            return -1;
        }
    }
    return 0;
}

PyDoc_STRVAR(balance_doc,
"balance(a, n, e)\n"
"\n"
"Fill e (n) with the balancing exponents of the n x n matrix a (expm.balance). a must be\n"
"finite.");

static PyObject *
py_balance(PyObject *self, PyObject *args)
{
    PyObject *oa, *oe;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "OnO", &oa, &n, &oe)) {
        return NULL;
    }
    if (n < 1) {
        PyErr_SetString(PyExc_ValueError, "n must be >= 1");
        return NULL;
    }
    Py_buffer v[2];
    const ArrayArg arg[2] = {{oa, "a", 'd', 0, 0, MUL(n, n)}, {oe, "e", 'd', 1, 0, n}};
    if (get_buffers(arg, v, 2) != 0) {
        return NULL;
    }
    PyObject *ret = NULL;
    if (!all_finite((const double *)v[0].buf, n * n)) {
        PyErr_SetString(PyExc_ValueError, "a: every entry must be finite");
    }
    else {
        double *work = malloc(sizeof(double) * (size_t)(n * n + 3 * n));
        if (!work) {
            PyErr_NoMemory();
        }
        else {
            Py_BEGIN_ALLOW_THREADS
            balance_core((const double *)v[0].buf, n, (double *)v[1].buf, work);
            Py_END_ALLOW_THREADS
            free(work);
            ret = Py_None;
            Py_INCREF(ret);
        }
    }
    release_buffers(v, 2);
    return ret;
}

PyDoc_STRVAR(expm_doc,
"expm(a, n, scaling, out) -> code\n"
"\n"
"Fill out (n x n) with exp(a) (expm.expm), balanced by the exponents scaling (n), or by\n"
"expm.balance's when scaling is None. Returns 0, or 1 (a is triangular), 2 (a non-finite\n"
"input or result), 3 (a singular Pade denominator): out is then left as it was and the\n"
"caller runs the NumPy path.");

static PyObject *
py_expm(PyObject *self, PyObject *args)
{
    PyObject *oa, *osc, *oo;
    Py_ssize_t n;
    if (!PyArg_ParseTuple(args, "OnOO", &oa, &n, &osc, &oo)) {
        return NULL;
    }
    if (n < 1) {
        PyErr_SetString(PyExc_ValueError, "n must be >= 1");
        return NULL;
    }
    Py_buffer v[3];     /* a, scaling (None: balanced here), out */
    const ArrayArg arg[3] = {{oa, "a", 'd', 0, 0, MUL(n, n)}, {osc, "scaling", 'd', 0, 1, n},
                             {oo, "out", 'd', 1, 0, MUL(n, n)}};
    if (get_buffers(arg, v, 3) != 0) {
        return NULL;
    }
    int code;
    Py_BEGIN_ALLOW_THREADS
    code = expm_core((const double *)v[0].buf, n, (const double *)v[1].buf,
                     (double *)v[2].buf);
    Py_END_ALLOW_THREADS
    release_buffers(v, 3);
    return code == MX_NOMEM ? PyErr_NoMemory() : PyLong_FromLong(code);
}

PyDoc_STRVAR(pairs_doc,
"pairs(A, B, dt, n, r, scaling, entries, k, G, H) -> code\n"
"\n"
"Fill G (k, n, n) and H (k, n, r) with the derivatives of the sampled (Ad, Bd) with respect\n"
"to k A or B entries (frechet.zoh_derivatives); scaling: its n + r powers of two, or None.\n"
"entries (int64, k x 3): kind (0 = A, 1 = B), row, col. Returns 0, or 2 (a non-finite input\n"
"or result), 3 (a singular Pade denominator): G and H are then not valid (they may be\n"
"written) and the caller runs the NumPy path.");

static PyObject *
py_pairs(PyObject *self, PyObject *args)
{
    PyObject *oa, *ob, *osc, *oent, *og, *oh;
    double dt;
    Py_ssize_t n, r, k;
    if (!PyArg_ParseTuple(args, "OOdnnOOnOO", &oa, &ob, &dt, &n, &r, &osc, &oent, &k, &og,
                          &oh)) {
        return NULL;
    }
    if (n < 1 || r < 0 || k < 0) {
        PyErr_SetString(PyExc_ValueError, "need n >= 1, r >= 0 and k >= 0");
        return NULL;
    }
    Py_buffer v[6];     /* A, B, scaling (None: unbalanced), entries, G, H */
    const ArrayArg arg[6] = {
        {oa, "A", 'd', 0, 0, MUL(n, n)}, {ob, "B", 'd', 0, 0, MUL(n, r)},
        {osc, "scaling", 'd', 0, 1, add_size(n, r)}, {oent, "entries", 'q', 0, 0, ANY_LENGTH},
        {og, "G", 'd', 1, 0, MUL3(k, n, n)}, {oh, "H", 'd', 1, 0, MUL3(k, n, r)}};
    if (get_buffers(arg, v, 6) != 0) {
        return NULL;
    }
    if (check_entries(&v[3], k, n, r) != 0) {
        release_buffers(v, 6);
        return NULL;
    }
    int code;
    Py_BEGIN_ALLOW_THREADS
    code = pairs_core((const double *)v[0].buf, (const double *)v[1].buf, dt, n, r,
                      (const double *)v[2].buf, (const int64_t *)v[3].buf, k,
                      (double *)v[4].buf, (double *)v[5].buf);
    Py_END_ALLOW_THREADS
    release_buffers(v, 6);
    return code == MX_NOMEM ? PyErr_NoMemory() : PyLong_FromLong(code);
}

PyDoc_STRVAR(zoh_doc,
"zoh(A, B, dt, n, r, entries, k, Ad, BId, Bd, G, H) -> code\n"
"\n"
"LinearModel.discretize of a continuous model: fill Ad, BId (n x n), Bd (n x r) from the\n"
"balanced ZOH block's exponential and G (k, n, n), H (k, n, r) from its pairs (entries as\n"
"for pairs). Returns 0, or 1 (the ZOH block is triangular: A is upper triangular), 2 (a\n"
"non-finite input or result), 3 (a singular Pade denominator): the outputs are then not\n"
"valid (some may be written) and the caller runs the NumPy path.");

static PyObject *
py_zoh(PyObject *self, PyObject *args)
{
    PyObject *oa, *ob, *oent, *oad, *obid, *obd, *og, *oh;
    double dt;
    Py_ssize_t n, r, k;
    if (!PyArg_ParseTuple(args, "OOdnnOnOOOOO", &oa, &ob, &dt, &n, &r, &oent, &k, &oad, &obid,
                          &obd, &og, &oh)) {
        return NULL;
    }
    if (n < 1 || r < 0 || k < 0) {
        PyErr_SetString(PyExc_ValueError, "need n >= 1, r >= 0 and k >= 0");
        return NULL;
    }
    Py_buffer v[8];
    const ArrayArg arg[8] = {
        {oa, "A", 'd', 0, 0, MUL(n, n)}, {ob, "B", 'd', 0, 0, MUL(n, r)},
        {oent, "entries", 'q', 0, 0, ANY_LENGTH}, {oad, "Ad", 'd', 1, 0, MUL(n, n)},
        {obid, "BId", 'd', 1, 0, MUL(n, n)}, {obd, "Bd", 'd', 1, 0, MUL(n, r)},
        {og, "G", 'd', 1, 0, MUL3(k, n, n)}, {oh, "H", 'd', 1, 0, MUL3(k, n, r)}};
    if (get_buffers(arg, v, 8) != 0) {
        return NULL;
    }
    if (check_entries(&v[2], k, n, r) != 0) {
        release_buffers(v, 8);
        return NULL;
    }
    int code;
    Py_BEGIN_ALLOW_THREADS
    code = zoh_core((const double *)v[0].buf, (const double *)v[1].buf, dt, n, r,
                    (const int64_t *)v[2].buf, k, (double *)v[3].buf, (double *)v[4].buf,
                    (double *)v[5].buf, (double *)v[6].buf, (double *)v[7].buf);
    Py_END_ALLOW_THREADS
    release_buffers(v, 8);
    return code == MX_NOMEM ? PyErr_NoMemory() : PyLong_FromLong(code);
}

static PyMethodDef methods[] = {
    {"balance", py_balance, METH_VARARGS, balance_doc},
    {"expm", py_expm, METH_VARARGS, expm_doc},
    {"pairs", py_pairs, METH_VARARGS, pairs_doc},
    {"zoh", py_zoh, METH_VARARGS, zoh_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_matexp",
    "The zero-order-hold discretisation's matrix exponentials in C.", -1, methods, NULL, NULL,
    NULL, NULL,
};

PyMODINIT_FUNC
PyInit__matexp(void)
{
    return PyModule_Create(&module);
}
