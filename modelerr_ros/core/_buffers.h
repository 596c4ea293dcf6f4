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

#endif
