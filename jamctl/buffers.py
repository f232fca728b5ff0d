"""CasADi Functions called on NumPy arrays without conversions (CasADi's function buffers).

A plain call converts every NumPy input to a CasADi ``DM`` and every output back, ~35 ns per
value: 1.4 ms for one IDAS chunk's 768 x 50 states at N = 256, as much as evaluating a short
function. A buffer (``Function.buffer``) reads the inputs from NumPy memory and writes the
outputs into it: 0.06 ms for the same states. The values are the same bit for bit; errors are
raised as by a plain call (``RuntimeError``).

A buffer is one evaluation memory, so each thread has its own per Function: concurrent calls stay
as safe as plain CasADi calls. Buffers are kept for the life of the thread, so use this for
long-lived (cached) Functions only.
"""

from __future__ import annotations

import threading

import casadi as ca
import numpy as np

_local = threading.local()


class _Bound:
    """One Function's buffer in one thread, and the layout of its inputs and outputs: shapes,
    and for a sparse one the column-major positions of its nonzeros (None where dense)."""

    def __init__(self, fn: ca.Function):
        self.buffer, self.evaluate = fn.buffer()
        self.names = fn.name_in()
        self.shape_in = [(fn.size1_in(i), fn.size2_in(i)) for i in range(fn.n_in())]
        self.shape_out = [(fn.size1_out(j), fn.size2_out(j)) for j in range(fn.n_out())]
        self.nz_in = [_nonzeros(fn.sparsity_in(i)) for i in range(fn.n_in())]
        self.nz_out = [_nonzeros(fn.sparsity_out(j)) for j in range(fn.n_out())]
        self.zeros = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]


def _nonzeros(sp: ca.Sparsity) -> np.ndarray | None:
    return None if sp.is_dense() else np.asarray(sp.find(), dtype=np.intp)


def _bound(fn: ca.Function) -> _Bound:
    bound = _local.__dict__.setdefault("bound", {})
    b = bound.get(fn)
    if b is None:
        b = bound[fn] = _Bound(fn)
    return b


def _column_major(a, r: int, c: int, where: str) -> np.ndarray:
    """``a`` as the r x c input's values in column-major order: an array of that shape, a
    vector of r c values (r or c is 1), a scalar (repeated), or a column (r, 1) repeated over
    the c columns."""
    a = np.asarray(a, dtype=float)
    n = r * c
    if a.size == n and (a.shape == (r, c) or (min(r, c) == 1 and a.ndim <= 2)):
        return np.ascontiguousarray(a.T if a.ndim == 2 else a).ravel()
    if a.size == 1:
        return np.full(n, float(a.ravel()[0]))
    if a.shape in ((r,), (r, 1)) and c > 1:
        return np.tile(a.ravel(), c)
    raise ValueError(f"{where}: an array of shape {a.shape} for an input of shape ({r}, {c})")


def call(fn: ca.Function, *args, **named) -> list[np.ndarray]:
    """``fn`` on NumPy inputs, positional or by input name (an input not given is 0): every
    output as a new dense array of the output's shape (a column-major view; structural zeros
    of a sparse output are 0)."""
    b = _bound(fn)
    given = dict(enumerate(args))
    for name, value in named.items():
        given[b.names.index(name)] = value
    keep = []  # the input arrays must live until the evaluation
    for i, (r, c) in enumerate(b.shape_in):
        if not b.zeros[i].size:
            continue
        if i in given:
            data = _column_major(given[i], r, c, f"{fn.name()} input {b.names[i]}")
            if b.nz_in[i] is not None:
                data = data[b.nz_in[i]]  # a sparse input: its nonzeros only
        else:
            data = b.zeros[i]
        keep.append(data)
        b.buffer.set_arg(i, memoryview(data))
    raw = []
    for j, (r, c) in enumerate(b.shape_out):
        nz = b.nz_out[j]
        out = np.empty((c, r)) if nz is None else np.empty(len(nz))
        if out.size:
            b.buffer.set_res(j, memoryview(out))
        raw.append(out)
    b.evaluate()
    outs = []
    for out, nz, (r, c) in zip(raw, b.nz_out, b.shape_out):
        if nz is not None:  # a sparse output: its nonzeros scattered into zeros
            dense = np.zeros(r * c)
            dense[nz] = out
            out = dense.reshape(c, r)
        outs.append(out.T)
    return outs


def stats(fn: ca.Function) -> dict | None:
    """The statistics of this thread's last :func:`call` of ``fn`` (None if there was none)."""
    b = _local.__dict__.get("bound", {}).get(fn)
    return None if b is None else b.buffer.stats()
