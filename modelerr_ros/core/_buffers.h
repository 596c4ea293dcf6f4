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
 * The buffer checks of the compiled modules (_kernels, _matexp): every array comes in
 * through the buffer protocol as C-contiguous float64 (kind 'd') or int64 (kind 'q'), and
 * must hold at least the values the loops read or write; otherwise ValueError names it.
 * Included by each module's one C file (static: each gets its own copy).
 */

#ifndef MODELERR_BUFFERS_H
#define MODELERR_BUFFERS_H

#include <Python.h>
#include <string.h>

static int
get_buffer(PyObject *obj, Py_buffer *view, int writable, char kind, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_ValueError,
                     "%s: expected a C-contiguous%s array", name, writable ? " writable" : "");
        return -1;
    }
    const char *fmt = view->format ? view->format : "B";
    if (fmt[0] == '<' || fmt[0] == '=' || fmt[0] == '@') {
        fmt++;
    }
    int ok = (kind == 'd') ? (fmt[0] == 'd' && view->itemsize == 8)
                           : ((fmt[0] == 'q' || fmt[0] == 'l') && view->itemsize == 8);
    if (!ok) {
        PyErr_Format(PyExc_ValueError, "%s: expected %s", name,
                     kind == 'd' ? "float64" : "int64");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static int
check_len(Py_buffer *view, Py_ssize_t items, const char *name)
{
    if (items < 0 || view->len / view->itemsize < items) {
        PyErr_Format(PyExc_ValueError, "%s: %zd values needed, %zd given", name, items,
                     view->len / view->itemsize);
        return -1;
    }
    return 0;
}

/* the size of an argument whose length the caller checks itself (other negative sizes are
 * refused as "values needed") */
#define ANY_LENGTH PY_SSIZE_T_MIN
/* a size whose product does not fit in Py_ssize_t (refused as too large, see MUL) */
#define TOO_LARGE (PY_SSIZE_T_MIN + 1)

/*
 * The product of two sizes, or TOO_LARGE when it does not fit (or either is TOO_LARGE), so
 * that sizes given as huge numbers are refused instead of wrapping round to a small product
 * that a short buffer would pass. A negative size stays negative (refused by check_len).
 */
static inline Py_ssize_t
mul_size(Py_ssize_t a, Py_ssize_t b)
{
    if (a == TOO_LARGE || b == TOO_LARGE) {
        return TOO_LARGE;
    }
    if (a < 0 || b < 0) {
        return -1;
    }
    if (a != 0 && b > PY_SSIZE_T_MAX / a) {
        return TOO_LARGE;
    }
    return a * b;
}

/* the sum of two sizes, or TOO_LARGE when it does not fit (as mul_size for a product) */
static inline Py_ssize_t
add_size(Py_ssize_t a, Py_ssize_t b)
{
    if (a == TOO_LARGE || b == TOO_LARGE) {
        return TOO_LARGE;
    }
    if (a < 0 || b < 0) {
        return -1;
    }
    return b > PY_SSIZE_T_MAX - a ? TOO_LARGE : a + b;
}

#define MUL(a, b) mul_size((a), (b))
#define MUL3(a, b, c) mul_size(mul_size((a), (b)), (c))

/*
 * One array argument of a call: the object, its name, its kind ('d' or 'q'), whether the
 * call writes it, whether None stands for "not given" (its view is then empty: buf NULL),
 * and the values it must hold at least (ANY_LENGTH: the caller checks).
 */
typedef struct {
    PyObject *obj;
    const char *name;
    char kind;
    char writable;
    char optional;
    Py_ssize_t size;
} ArrayArg;

static void
release_buffers(Py_buffer *views, int count)
{
    for (int i = 0; i < count; i++) {
        PyBuffer_Release(&views[i]);    /* an empty view (obj NULL) is left alone */
    }
}

/*
 * Get the views of count arguments in order, each checked for its kind and length as soon as
 * it is gotten. Returns 0, or -1 with ValueError set for the first one that fails (every
 * view gotten is then released already).
 */
static int
get_buffers(const ArrayArg *args, Py_buffer *views, int count)
{
    for (int i = 0; i < count; i++) {
        if (args[i].optional && args[i].obj == Py_None) {
            memset(&views[i], 0, sizeof(Py_buffer));
            continue;
        }
        if (get_buffer(args[i].obj, &views[i], args[i].writable, args[i].kind,
                       args[i].name) != 0) {
            release_buffers(views, i);
            return -1;
        }
        if (args[i].size == TOO_LARGE) {
            PyErr_Format(PyExc_ValueError, "%s: the sizes given make more values than an "
                         "array can hold", args[i].name);
            release_buffers(views, i + 1);
            return -1;
        }
        if (args[i].size != ANY_LENGTH
                && check_len(&views[i], args[i].size, args[i].name) != 0) {
            release_buffers(views, i + 1);
            return -1;
        }
    }
    return 0;
}

#endif
