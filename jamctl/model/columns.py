"""One CasADi function of a column evaluated on many columns at once (``Function.map``), the
way jamctl evaluates a model function over cells, output rows or shapes.

Two costs shape it (measured with CasADi 3.7): building a map is O(columns) (23 ms for 26112
columns), so maps are built for power-of-two blocks of at most ``BLOCK`` columns and reused; and
converting NumPy arrays to CasADi costs ~35 ns per value, as much as evaluating a short
function, so the maps are called through buffers on the NumPy arrays themselves
(:mod:`jamctl.buffers`), and an input that is the same for every column is passed once (the map
does not repeat it).
"""

from __future__ import annotations

from functools import cache

import casadi as ca
import numpy as np

from jamctl import buffers

#: Largest number of columns per mapped call.
BLOCK = 4096


@cache
def _mapped(fn: ca.Function, n: int, shared: tuple[int, ...]) -> ca.Function:
    """``fn`` on ``n`` columns, the inputs ``shared`` the same for all of them."""
    return fn.map(f"{fn.name()}_on_{n}", "serial", n, list(shared), [])


def _block(a: np.ndarray, i0: int, k: int, B: int) -> np.ndarray:
    """Columns ``i0 .. i0 + k`` of ``a`` as a block of ``B``: the last block repeats its last
    column (those values are dropped)."""
    blk = a[:, i0 : i0 + k]
    if k == B:
        return blk
    return np.concatenate([blk, np.repeat(blk[:, -1:], B - k, axis=1)], axis=1)


def on_columns(fn: ca.Function, n: int, *args) -> list[np.ndarray]:
    """``fn`` on ``n`` columns: an argument given as a 2-D array ``(fn.size1_in(i), n)`` is
    mapped (one column each); any other argument is the input itself, the same for every
    column. Returns every output as an array ``(rows, n)`` (outputs must be columns)."""
    if any(fn.size2_out(j) != 1 for j in range(fn.n_out())):
        raise ValueError(f"{fn.name()}: on_columns needs column outputs (vec a matrix output)")
    mapped = [
        isinstance(a, np.ndarray) and a.ndim == 2 and a.shape == (fn.size1_in(i), n) and n > 1
        for i, a in enumerate(args)
    ]
    B = min(BLOCK, 1 << max(0, (n - 1).bit_length()))  # a power of two: few maps are built
    F = _mapped(fn, B, tuple(i for i, m in enumerate(mapped) if not m))
    outs = [np.empty((fn.size1_out(j), n)) for j in range(fn.n_out())]
    for i0 in range(0, n, B):
        k = min(B, n - i0)
        blk = [_block(a, i0, k, B) if m else a for a, m in zip(args, mapped)]
        for j, r in enumerate(buffers.call(F, *blk)):
            outs[j][:, i0 : i0 + k] = r[:, :k]
    return outs
