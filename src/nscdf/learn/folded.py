"""Cell-folded evaluation of the distance networks for large batches (values, gradients).

A ReLU network is affine wherever its activation pattern is fixed. Over a small box of
configurations most neurons are provably fixed: always off (they contribute nothing) or
always on (they are affine in the inputs and fold into the next layer's weights). This
module splits the joint-limit box into a grid of cells and, per cell and per network
component, keeps only the neurons whose sign the bounds cannot decide:

* layer 1 is affine in ``q``, so its range over a cell is exact (centre +- |A| radius);
* layer 2's pre-activation is ``W2[:, U1] relu(z1[U1]) + L2 q + m2`` with the always-on
  layer-1 neurons folded into ``L2, m2``; it is bounded two ways, both sound, and the
  intersection kept: by intervals (``relu(z1[U1])`` in ``[0, max z1]``) and by linear
  relaxations of the undecided ReLUs (``sl z <= relu(z) <= su z + iu``, DeepPoly), which
  keep the dependence on ``q`` and are bounded exactly over the cell;
* layer 3 likewise, with the always-on layer-2 neurons folded into ``P u1 + Q u2 + R q + s``
  and the relaxations back-substituted through both ReLU layers (only the undecided
  neurons need it, so the matrices are small); the always-on layer-3 neurons fold into
  one affine output term.

What is left per cell is a small network on the features ``f = (q, 1, u1, u2)`` (``u1, u2``
the undecided neurons of layers 1 and 2). The same bounds, carried through the output
layer, give each cell lower bounds of the component's value (``vlo``, ``vlin``), with which
the small-batch kernel (:func:`fold_rows_min`) skips components that cannot be a row's
minimum. Gains in multiply-adds per row (dense / folded) of the trained quick networks,
one random obstacle, default budget of 1296 cells: sc3's sphere network 44.5x (10^3
cells), its self network 24.9x; wd 40.9x and 12.3x; sc4 11.6x and 7.7x (6^4 cells); mr's
self network 141x (36^2 cells per robot), but its obstacle network only 3.8x (7.3x on 8^4
cells, at 95 MB and a 2.7 s build). With the value kernel
below that is still 1.9x faster than the dense BLAS products (10^5 values 33 against 55-60
ms), so the field folds networks from a gain of 2.5 (``NeuralSCDF(fold_min_gain=2.5)``; the
gain is first estimated on 48 cells, so a network below it is never built). The interval
bounds alone (1024-cell budget) gave 28x, 20x, 22x, 7.3x, 3.2x, 2.3x, 114x and 1.3x. The
values equal the dense network's up to float32 rounding of the folded weights
(``tests/test_learn.py`` holds them to 1e-5, on cell faces and box corners too). Rows
outside the box are not folded (the caller evaluates them densely).

The kernels sort the rows by cell (counting sort) and split the cells over threads (they
release the GIL). Values run transposed (:func:`_rows_min_lanes`): a cell's rows in blocks
of up to 256, the features stored feature-major, so a layer is a sum of vector FMAs over
the rows, four inputs per pass, with no horizontal sums; against the row kernel below (one
dot product per row and neuron) that made 10^5 values of sc3's sphere network 14.5 -> 6.7
ms, sc4's 33 -> 17, wd's 15 -> 7.5, mr's 51 -> 29-38 (two threads; one thread, mr: 98 ->
58-65 ms, dense BLAS 87). Gradients use the row kernel (:func:`_rows_min`), which runs each
cell's rows against that cell's weights, pads rows to 32 entries so that LLVM's 8-lane x
4-accumulator vectorised dot products have no scalar remainder, and backpropagates the rows
whose minimum a component improves. The cells are built once per world (0.8 s for sc3's
two networks, 1.2 s for sc4's). They serve values and, for :meth:`NeuralSCDF.value_and_grad
<nscdf.learn.field.NeuralSCDF.value_and_grad>`, the gradient of the minimising component:
a row whose minimum a component improves is backpropagated through that cell's network
(the ReLU masks are the signs of the stored activations); rows whose minimum does not
change cost no backward pass.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numba import njit

from nscdf._boxed import ArgsBox, box_borrowed

__all__ = ["FoldedComponent", "FoldedGroup", "fold_component", "folded_min", "folded_values", "group_components"]


@dataclass
class _CellArrays:
    """Per-cell arrays of folded networks, cell (or component x cell) ``x`` at index ``x``.

    Attributes:
        n1, n2, n3: undecided neurons of layers 1-3.
        o1, o2, o3: (n + 1,) offsets of each block in ``a1``, ``b2``, ``b3``.
        a1: flat float32, per cell ``n1`` rows ``(A[U1] (r), c[U1])``.
        b2: flat float32, per cell ``n2`` rows over the features ``(q, 1, u1)``, padded.
        b3: flat float32, per cell ``n3 + 1`` rows over ``f = (q, 1, u1, u2)``, padded: the
            undecided layer-3 neurons, then the folded always-on part of the output.
        ow: (n + 1,) offsets into ``w4u``; w4u: flat float32 output weights of the
            undecided layer-3 neurons.
        vlo: (n,) float32 lower bound of the component's output over the cell (its bias
            included, rounded down by :data:`_BOUND_SLACK`): a component whose bound is at
            least a row's smallest value so far cannot be its minimum.
        vlin: flat float64, per cell ``r + 1`` entries ``(slope (r), offset)``: a linear
            lower bound ``slope . q + offset`` of the output over the cell (the relaxation
            before it is minimised over the cell; offset less :data:`_BOUND_SLACK`), at a
            row much tighter than ``vlo`` where the cells are wide.
    """

    n1: np.ndarray
    n2: np.ndarray
    n3: np.ndarray
    o1: np.ndarray
    o2: np.ndarray
    o3: np.ndarray
    a1: np.ndarray
    b2: np.ndarray
    b3: np.ndarray
    ow: np.ndarray
    w4u: np.ndarray
    vlo: np.ndarray
    vlin: np.ndarray


_CELL_FIELDS = ("n1", "n2", "n3", "o1", "o2", "o3", "a1", "b2", "b3", "ow", "w4u", "vlo", "vlin")

#: subtracted from each cell's output bound before it is stored: far above the float32
#: rounding of the folded weights (values within 1e-6 of the dense network's), so a
#: component skipped by the bound would not have changed a row's minimum as evaluated
_BOUND_SLACK = 1e-4


@dataclass
class FoldedComponent(_CellArrays):
    """The folded cells of one network component (one obstacle, or one self group): the
    per-cell arrays of :class:`_CellArrays` and the grid.

    Attributes:
        dims: (r,) input coordinates the component reads (the others have zero weight).
        lo, hi: (r,) corners of the cell grid (rows outside ``[lo, hi]`` are not folded).
        width: (r,) cell widths.
        k: (r,) cells per coordinate; cell index ``sum_i idx_i * stride_i``.
        stride: (r,) index strides.
        b4: output bias.
        macs: mean multiply-adds per row over the cells (dense: ``dense_macs``).
    """

    dims: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    width: np.ndarray
    k: np.ndarray
    stride: np.ndarray
    b4: float
    macs: float
    dense_macs: float

    @property
    def n_cells(self) -> int:
        return len(self.n1)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.a1, self.b2, self.b3, self.w4u, self.o1, self.o2, self.o3, self.ow))


def _pos(m: np.ndarray) -> np.ndarray:
    return np.maximum(m, 0.0)


#: row padding of layers 2 and 3: LLVM vectorises the kernel's dot products 8 lanes x 4
#: accumulators wide, so a row of fewer than 32 entries would run its scalar remainder
#: (measured: 0.2 ns per multiply-add at 16 entries, 0.08 at 32)
_PAD = 32


def _relax(lo: np.ndarray, hi: np.ndarray):
    """Linear bounds of ``relu(z)`` for ``z`` in ``[lo, hi]`` (DeepPoly):
    ``sl z <= relu(z) <= su z + iu``, exact for decided neurons; an undecided one takes the
    chord above and ``z`` or 0 below (the one with the smaller area)."""
    und = (hi > 0.0) & (lo < 0.0)
    su = np.where(hi <= 0.0, 0.0, 1.0)
    su[und] = hi[und] / (hi[und] - lo[und])
    iu = np.where(und, -su * lo, 0.0)
    sl = np.where(hi <= 0.0, 0.0, 1.0)
    sl[und] = (hi[und] > -lo[und]).astype(float)
    return su, iu, sl


def _relaxed_bounds(E, Lq, k, relax1, A1, c1, mid, rad):
    """Bounds of ``E u1 + Lq q + k`` over the box ``mid +- rad``, ``u1 = relu(A1 q + c1)``
    (the undecided layer-1 neurons) replaced by its upper or lower linear bound by the sign
    of its coefficient: linear in q, then bounded exactly over the box."""
    su, iu, sl = relax1
    P, N = np.maximum(E, 0.0), np.minimum(E, 0.0)
    cu, cl = P * su + N * sl, P * sl + N * su
    mu, ml = cu @ A1 + Lq, cl @ A1 + Lq
    hi = mu @ mid + np.abs(mu) @ rad + cu @ c1 + P @ iu + k
    lo = ml @ mid - np.abs(ml) @ rad + cl @ c1 + N @ iu + k
    return lo, hi


def _relaxed_lower(E, Lq, k, relax1, A1, c1):
    """The linear lower bound that :func:`_relaxed_bounds` minimises over the box, for one
    row (``E`` (n1,), ``Lq`` (r,), ``k`` a number): ``(slope (r,), offset)`` with ``E u1 +
    Lq q + k >= slope . q + offset`` for every ``q`` of the cell (the lower relaxation of a
    ReLU holds everywhere, the upper one over the neuron's interval)."""
    su, iu, sl = relax1
    P, N = np.maximum(E, 0.0), np.minimum(E, 0.0)
    cl = P * sl + N * su
    return cl @ A1 + Lq, float(cl @ c1 + N @ iu + k)


def _pad(n: int, mult: int) -> int:
    return -(-n // mult) * mult


def _pad_rows(m: np.ndarray, mult: int) -> np.ndarray:
    """Rows zero-padded to a multiple of ``mult`` entries, flattened."""
    out = np.zeros((m.shape[0], _pad(m.shape[1], mult)))
    out[:, : m.shape[1]] = m
    return out.ravel()


def fold_component(A: np.ndarray, c: np.ndarray, w2: np.ndarray, b2: np.ndarray, w3: np.ndarray,
                   b3: np.ndarray, w4: np.ndarray, b4: float, lower: np.ndarray,
                   upper: np.ndarray, max_cells: int = 1296, probe: int = 0):
    """Fold one component ``v(q) = w4 . relu(W3 relu(W2 relu(A q + c) + b2) + b3) + b4``
    over a grid of at most ``max_cells`` cells covering ``[lower, upper]``.

    Args:
        A: (H1, D) first-layer weights on the field's coordinates; c: (H1,) offset.
        w2, b2, w3, b3, w4, b4: the other layers (weights (out, in)).
        lower, upper: (D,) the box (joint limits).
        max_cells: cell budget; cells per coordinate ``floor(max_cells ** (1 / r))`` over
            the r coordinates the component reads.
        probe: if positive, only estimates on that many evenly spread cells are returned: a
            cheap test before a full build that would not pay or not fit.

    Returns:
        The :class:`FoldedComponent`; with ``probe``, ``(gain, megabytes)``: the estimated
        dense / folded multiply-adds per row and the size of the full build.
    """
    A = np.asarray(A, dtype=np.float64)
    dims = np.flatnonzero(np.any(A != 0.0, axis=0))
    if len(dims) == 0:
        dims = np.array([0])
    r = len(dims)
    A = A[:, dims]
    c, w2, b2, w3, b3, w4 = (np.asarray(x, dtype=np.float64) for x in (c, w2, b2, w3, b3, w4))
    lo = np.asarray(lower, dtype=np.float64)[dims]
    hi = np.asarray(upper, dtype=np.float64)[dims]
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError("fold_component needs a finite box with upper > lower")
    kk = max(1, int(math.floor(max_cells ** (1.0 / r) + 1e-9)))
    k = np.full(r, kk, dtype=np.int64)
    width = (hi - lo) / k
    stride = np.ones(r, dtype=np.int64)
    for i in range(r - 2, -1, -1):
        stride[i] = stride[i + 1] * k[i + 1]
    C = int(np.prod(k))
    idx = np.stack(np.unravel_index(np.arange(C), tuple(k)), axis=1)  # (C, r)
    clo = lo + idx * width
    mid = clo + width / 2
    rad = np.broadcast_to(width / 2, mid.shape)
    # layer 1, exact over each cell: (C, H1)
    m1 = mid @ A.T + c
    r1 = rad @ np.abs(A).T
    l1, u1 = m1 - r1, m1 + r1
    n1s, n2s, n3s = np.zeros(C, np.int64), np.zeros(C, np.int64), np.zeros(C, np.int64)
    a1s, b2s, b3s, w4s = [], [], [], []
    vlo = np.full(C, -np.inf)
    vlin = np.zeros((C, r + 1))
    vlin[:, r] = -np.inf
    macs = 0.0
    H1, H2, H3 = A.shape[0], w2.shape[0], w3.shape[0]
    dense_macs = float(H1 * r + H2 * H1 + H3 * H2 + H3)
    todo = range(C) if not (0 < probe < C) else np.unique(np.linspace(0, C - 1, probe).astype(int))
    for ci in todo:
        on1, und1 = l1[ci] >= 0.0, (u1[ci] > 0.0) & (l1[ci] < 0.0)
        U1 = np.flatnonzero(und1)
        u1hi = u1[ci, U1]
        # layer 2 = W2[:, U1] u1 + L2 q + m2 (always-on layer-1 neurons folded)
        L2 = w2[:, on1] @ A[on1]
        m2 = w2[:, on1] @ c[on1] + b2
        W2u = w2[:, U1]
        cen2 = L2 @ mid[ci] + m2
        rr2 = np.abs(L2) @ rad[ci]
        hi2 = cen2 + rr2 + _pos(W2u) @ u1hi
        lo2 = cen2 - rr2 - _pos(-W2u) @ u1hi
        # tighter: linear relaxations of the undecided layer-1 ReLUs keep the dependence
        # on q (DeepPoly); both bounds are sound, so is their intersection
        relax1 = _relax(l1[ci, U1], u1[ci, U1])
        A1, c1 = A[U1], c[U1]
        dlo, dhi = _relaxed_bounds(W2u, L2, m2, relax1, A1, c1, mid[ci], rad[ci])
        lo2, hi2 = np.maximum(lo2, dlo), np.minimum(hi2, dhi)
        on2, und2 = lo2 >= 0.0, (hi2 > 0.0) & (lo2 < 0.0)
        U2 = np.flatnonzero(und2)
        u2hi = hi2[U2]
        # layer 3 = P u1 + Q u2 + R q + s (always-on layer-2 neurons folded)
        w3on = w3[:, on2]
        P = w3on @ W2u[on2]
        R = w3on @ L2[on2]
        s = w3on @ m2[on2] + b3
        Q = w3[:, U2]
        cen3 = R @ mid[ci] + s
        rr3 = np.abs(R) @ rad[ci]
        hi3 = cen3 + rr3 + _pos(P) @ u1hi + _pos(Q) @ u2hi
        lo3 = cen3 - rr3 - _pos(-P) @ u1hi - _pos(-Q) @ u2hi
        # and back-substituted: u2 = relu(z2[U2]) by its linear bounds in
        # z2 = W2u u1 + L2 q + m2, then u1 as above (decided neurons are exact already)
        su2, iu2, sl2 = _relax(lo2[U2], hi2[U2])
        Qp, Qn = np.maximum(Q, 0.0), np.minimum(Q, 0.0)
        W2U, L2U, m2U = W2u[U2], L2[U2], m2[U2]
        G = Qp * su2 + Qn * sl2
        _, dhi = _relaxed_bounds(P + G @ W2U, R + G @ L2U, s + G @ m2U + Qp @ iu2, relax1, A1,
                                 c1, mid[ci], rad[ci])
        G = Qp * sl2 + Qn * su2
        dlo, _ = _relaxed_bounds(P + G @ W2U, R + G @ L2U, s + G @ m2U + Qn @ iu2, relax1, A1,
                                 c1, mid[ci], rad[ci])
        lo3, hi3 = np.maximum(lo3, dlo), np.minimum(hi3, dhi)
        on3, und3 = lo3 >= 0.0, (hi3 > 0.0) & (lo3 < 0.0)
        # the output's lower bound over the cell, both ways: intervals of relu(z3), and
        # w4 . relu(z3) >= cz . z3 + wn . iu3 (each ReLU by its lower relaxation where its
        # weight is positive, its upper one where negative) back-substituted like layer 3
        su3, iu3, sl3 = _relax(lo3, hi3)
        wp, wn = np.maximum(w4, 0.0), np.minimum(w4, 0.0)
        ibp = wp @ np.maximum(lo3, 0.0) + wn @ np.maximum(hi3, 0.0)
        cz = wp * sl3 + wn * su3
        Qc = cz @ Q
        Gc = np.maximum(Qc, 0.0) * sl2 + np.minimum(Qc, 0.0) * su2
        slope, off = _relaxed_lower((cz @ P) + Gc @ W2U, (cz @ R) + Gc @ L2U,
                                    cz @ s + wn @ iu3 + Gc @ m2U + np.minimum(Qc, 0.0) @ iu2,
                                    relax1, A1, c1)
        vlo[ci] = max(ibp, float(slope @ mid[ci] - np.abs(slope) @ rad[ci] + off)) + b4
        vlin[ci, :r], vlin[ci, r] = slope, off + b4 - _BOUND_SLACK
        # features f = (q, 1, u1, u2): every layer reads a prefix; rows of layers 2 and 3
        # zero-padded to _PAD entries
        F = np.concatenate([R, s[:, None], P, Q], axis=1)  # (H3, r + 1 + n1 + n2)
        out_lin = w4[on3] @ F[on3]
        a1s.append(np.concatenate([A[U1], c[U1, None]], axis=1).ravel())
        b2s.append(_pad_rows(np.concatenate([L2[U2], m2[U2, None], W2u[U2]], axis=1), _PAD))
        b3s.append(_pad_rows(np.concatenate([F[und3], out_lin[None]], axis=0), _PAD))
        w4s.append(w4[und3])
        n1s[ci], n2s[ci], n3s[ci] = len(U1), len(U2), int(und3.sum())
        macs += len(U1) * (r + 1) + len(U2) * (len(U1) + r + 1) + (n3s[ci] + 1) * F.shape[1]
    if probe > 0:
        floats = sum(len(x) for parts in (a1s, b2s, b3s, w4s) for x in parts)
        return dense_macs / max(macs / len(todo), 1.0), 4.0 * floats * C / len(todo) / 1e6
    f32 = lambda parts: np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros(0), dtype=np.float32)
    offs = lambda parts: np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
    return FoldedComponent(
        dims=dims.astype(np.int64), lo=lo, hi=hi, width=width, k=k, stride=stride,
        n1=n1s, n2=n2s, n3=n3s, o1=offs(a1s), o2=offs(b2s), o3=offs(b3s),
        a1=f32(a1s), b2=f32(b2s), b3=f32(b3s), ow=offs(w4s), w4u=f32(w4s),
        vlo=np.nextafter((vlo - _BOUND_SLACK).astype(np.float32), np.float32(-np.inf)),
        vlin=vlin.ravel(), b4=float(b4),
        macs=macs / C, dense_macs=dense_macs,
    )


@njit(cache=True, nogil=True)
def _cells(q, dims, lo, hi, width, k, stride, cell):
    """Cell index of every row (-1 outside the box, or NaN)."""
    for b in range(q.shape[0]):
        ci = 0
        for i in range(dims.shape[0]):
            x = q[b, dims[i]]
            if not (lo[i] <= x <= hi[i]):
                ci = -1
                break
            j = int((x - lo[i]) / width[i])
            ci += min(j, k[i] - 1) * stride[i]
        cell[b] = ci


@njit(cache=True, nogil=True, fastmath=True)
def _dot(w, f, n):
    """``w[:n] . f[:n]`` (reassociated: LLVM vectorises it 8 lanes x 4 accumulators; the
    operands are finite)."""
    z = np.float32(0.0)
    for i in range(n):
        z += w[i] * f[i]
    return z


@njit(cache=True, nogil=True, inline="always")
def _cell_net(x, r, n1, n2, n3, o1, o2, o3, a1, b2, b3, ow, w4u):
    """The small network of per-cell entry ``x`` (a component's cell) over ``r`` inputs:
    ``(m1, m2, m3, w2, w3, A1, B2, B3, W4)``, views into the flat arrays (``w2``, ``w3``:
    the padded widths of layers 2 and 3)."""
    m1, m2, m3 = n1[x], n2[x], n3[x]
    w2 = (r + m1 + _PAD) // _PAD * _PAD
    w3 = (r + m1 + m2 + _PAD) // _PAD * _PAD
    A1 = a1[o1[x]:o1[x + 1]].reshape((m1, r + 1))
    B2 = b2[o2[x]:o2[x + 1]].reshape((m2, w2))
    B3 = b3[o3[x]:o3[x + 1]].reshape((m3 + 1, w3))
    W4 = w4u[ow[x]:ow[x + 1]]
    return m1, m2, m3, w2, w3, A1, B2, B3, W4


@njit(cache=True, nogil=True, inline="always")
def _cell_value(f, g, z3, r, m1, m2, m3, w2, w3, A1, B2, B3, W4):
    """A row's value through one cell's network (without the output bias): ``f`` holds
    ``(q, 1)`` in its first ``r + 1`` slots and receives ``u1, u2``; ``z3`` the layer-3
    pre-activations (for the gradient); ``g`` scratch."""
    zero = np.float32(0.0)
    for j in range(m1):
        z = A1[j, r]
        for i in range(r):
            z += A1[j, i] * f[i]
        f[r + 1 + j] = max(z, zero)
    # layer 2 into g first: its rows' padded reads reach the slots being written, and a
    # vector load over a just-stored scalar stalls store forwarding (measured: 2x slower)
    for j in range(m2):
        g[j] = max(_dot(B2[j], f, w2), zero)
    for j in range(m2):
        f[r + 1 + m1 + j] = g[j]
    v = _dot(B3[m3], f, w3)
    for j in range(m3):  # branch-free: the signs are unpredictable
        z = _dot(B3[j], f, w3)
        z3[j] = z
        v += W4[j] * max(z, zero)
    return v


@njit(cache=True, nogil=True)
def _rows_min(q, order, start, cells, dims, C, n1, n2, n3, o1, o2, o3, a1, b2, b3, ow, w4u,
              b4, out, grad, f, g):
    """``out[row] = min(out[row], v_1(row), ..., v_M(row))`` for the rows
    ``order[start[c]:start[c + 1]]`` of each cell ``c`` in ``cells``, ``v_j`` the folded
    component ``j`` of a group (its cell ``c`` at index ``j * C + c`` of the per-cell
    arrays). ``f`` (features ``(q, 1, u1, u2)``) and ``g`` are zeroed scratch vectors of
    the padded width; padded weights are zero and the features finite, so the padding adds
    exact zeros. With ``grad`` of shape (B, D) (not (0, D)), a row whose minimum improves
    also gets the gradient of the improving component (backpropagated through the cell's
    network: the ReLU masks are the signs of ``u1``, ``u2`` and of the stored layer-3
    pre-activations), zero on the coordinates it does not read."""
    r = dims.shape[0]
    M = b4.shape[0]
    zero = np.float32(0.0)
    want = grad.shape[0] > 0
    z3 = np.zeros(max(n3.max(), 1), dtype=np.float32)  # layer-3 pre-activations of a row
    gf = np.zeros(f.shape[0], dtype=np.float32)
    for ci in cells:
        lo, hi = start[ci], start[ci + 1]
        if hi == lo:
            continue
        for comp in range(M):  # a component's cell views once, then its rows
            m1, m2, m3, w2, w3, A1, B2, B3, W4 = _cell_net(comp * C + ci, r, n1, n2, n3, o1, o2,
                                                           o3, a1, b2, b3, ow, w4u)
            c4 = b4[comp]
            for t in range(lo, hi):
                row = order[t]
                for i in range(r):
                    f[i] = np.float32(q[row, dims[i]])
                f[r] = 1.0
                v = c4 + _cell_value(f, g, z3, r, m1, m2, m3, w2, w3, A1, B2, B3, W4)
                if v < out[row]:
                    out[row] = v
                    if want:  # d v / d f, then back through layers 2 and 1 to q
                        for i in range(w3):
                            gf[i] = B3[m3, i]
                        for j in range(m3):
                            if z3[j] > zero:
                                wj = W4[j]
                                for i in range(w3):
                                    gf[i] += wj * B3[j, i]
                        for j in range(m2):  # padded entries add zeros to the u2 slots
                            if f[r + 1 + m1 + j] > zero:
                                gj = gf[r + 1 + m1 + j]
                                for i in range(w2):
                                    gf[i] += gj * B2[j, i]
                        for j in range(m1):
                            if f[r + 1 + j] > zero:
                                gj = gf[r + 1 + j]
                                for i in range(r):
                                    gf[i] += gj * A1[j, i]
                        for d in range(grad.shape[1]):
                            grad[row, d] = 0.0
                        for i in range(r):
                            grad[row, dims[i]] = gf[i]


#: rows per block of :func:`_rows_min_lanes` (a cell's rows in blocks of this many lanes)
_BLOCK = 256


@njit(cache=True, nogil=True, fastmath={"contract"})
def _lanes_layer(W, X, k, m, Z, nb):
    """``Z[j, :nb] = sum_{i < k} W[j, i] X[i, :nb]`` for ``j < m``: the rows of a block in
    the vector lanes, four inputs per pass (``k`` a multiple of 4 within ``W``'s padded
    rows), so each multiply-add is a vector FMA with no horizontal sum."""
    for j in range(m):
        z = Z[j]
        for t in range(nb):
            z[t] = 0.0
    for i in range(0, k, 4):
        x0, x1, x2, x3 = X[i], X[i + 1], X[i + 2], X[i + 3]
        for j in range(m):
            c0, c1, c2, c3 = W[j, i], W[j, i + 1], W[j, i + 2], W[j, i + 3]
            z = Z[j]
            for t in range(nb):
                z[t] += c0 * x0[t] + c1 * x1[t] + c2 * x2[t] + c3 * x3[t]


@njit(cache=True, nogil=True)
def _rows_min_lanes(q, order, start, cells, dims, C, n1, n2, n3, o1, o2, o3, a1, b2, b3, ow,
                    w4u, b4, out, xbuf, zbuf):
    """Values only, as :func:`_rows_min` without ``grad``, transposed: a cell's rows in
    blocks of up to :data:`_BLOCK`, the features of a block stored feature-major
    (``X[feature, row]``), so every layer is a sum of vector FMAs over the rows
    (:func:`_lanes_layer`) instead of one dot product per row and neuron. ``xbuf``,
    ``zbuf``: float32 scratch of at least ``(group width) x _BLOCK`` and
    ``(max(n2, n3 + 1)) x _BLOCK`` entries. (One thread, 10^5 rows, mr's obstacle network
    on 6^4 cells: 58-65 ms against 98 for the row kernel and 87 for the dense BLAS
    products.)"""
    r = dims.shape[0]
    M = b4.shape[0]
    zero = np.float32(0.0)
    for ci in cells:
        lo, hi = start[ci], start[ci + 1]
        for b0 in range(lo, hi, _BLOCK):
            nb = min(_BLOCK, hi - b0)
            nbp = (nb + 7) // 8 * 8  # whole vectors; the extra lanes hold zeros
            for comp in range(M):
                x = comp * C + ci
                m1, m2, m3 = n1[x], n2[x], n3[x]
                w2 = (r + m1 + _PAD) // _PAD * _PAD
                w3 = (r + m1 + m2 + _PAD) // _PAD * _PAD
                k2 = (r + 1 + m1 + 3) // 4 * 4  # <= w2: padded weights are zero
                k3 = (r + 1 + m1 + m2 + 3) // 4 * 4  # <= w3
                A1 = a1[o1[x]:o1[x + 1]].reshape((m1, r + 1))
                B2 = b2[o2[x]:o2[x + 1]].reshape((m2, w2))
                B3 = b3[o3[x]:o3[x + 1]].reshape((m3 + 1, w3))
                W4 = w4u[ow[x]:ow[x + 1]]
                X = xbuf[: k3 * nbp].reshape((k3, nbp))
                if comp == 0:  # features (q, 1): shared by the group's components
                    for i in range(r):
                        xi = X[i]
                        for t in range(nb):
                            xi[t] = q[order[b0 + t], dims[i]]
                        for t in range(nb, nbp):
                            xi[t] = 0.0
                    for t in range(nbp):
                        X[r, t] = 1.0
                for j in range(m1):  # layer 1: r axpys per neuron
                    xj = X[r + 1 + j]
                    c = A1[j, r]
                    for t in range(nbp):
                        xj[t] = c
                    for i in range(r):
                        a, xi = A1[j, i], X[i]
                        for t in range(nbp):
                            xj[t] += a * xi[t]
                    for t in range(nbp):
                        xj[t] = max(xj[t], zero)
                for i in range(r + 1 + m1, k3):  # slots the padded weights read: zeros
                    xi = X[i]
                    for t in range(nbp):
                        xi[t] = 0.0
                if m2 > 0:
                    Z = zbuf[: m2 * nbp].reshape((m2, nbp))
                    _lanes_layer(B2, X, k2, m2, Z, nbp)
                    for j in range(m2):
                        xj, zj = X[r + 1 + m1 + j], Z[j]
                        for t in range(nbp):
                            xj[t] = max(zj[t], zero)
                Z = zbuf[: (m3 + 1) * nbp].reshape((m3 + 1, nbp))
                _lanes_layer(B3, X, k3, m3 + 1, Z, nbp)
                v = Z[m3]  # the folded always-on part, then the undecided neurons
                for j in range(m3):
                    wj, zj = W4[j], Z[j]
                    for t in range(nbp):
                        v[t] += wj * max(zj[t], zero)
                c4 = b4[comp]
                for t in range(nb):
                    row = order[b0 + t]
                    out[row] = min(out[row], v[t] + c4)


@njit(cache=True, nogil=True)
def _cell_sort(cell, n_cells, order, start):
    """Counting sort of the rows with ``cell >= 0``: ``order[start[c]:start[c + 1]]`` are
    the rows of cell ``c`` (ascending); returns the number of rows sorted."""
    for c in range(n_cells + 1):
        start[c] = 0
    for b in range(cell.shape[0]):
        if cell[b] >= 0:
            start[cell[b] + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    pos = start[:n_cells].copy()
    for b in range(cell.shape[0]):
        c = cell[b]
        if c >= 0:
            order[pos[c]] = b
            pos[c] += 1
    return start[n_cells]


@dataclass
class FoldedGroup(_CellArrays):
    """Folded components on one cell grid (the same coordinates and cells), evaluated in
    one pass over the rows: their per-cell arrays concatenated, component ``j``'s cell
    ``c`` at index ``j * C + c``."""

    grid: FoldedComponent  # the first component: dims, lo, hi, width, k, stride
    b4: np.ndarray
    width: int


def group_components(fcs: list[FoldedComponent]) -> list[FoldedGroup]:
    """Group folded components by cell grid."""
    groups: dict[tuple, list[FoldedComponent]] = {}
    for fc in fcs:
        key = (fc.dims.tobytes(), fc.k.tobytes(), fc.lo.tobytes(), fc.hi.tobytes())
        groups.setdefault(key, []).append(fc)
    out = []
    for members in groups.values():
        def cat(name: str, offsets: bool = False, members=members):
            parts, base = [], 0
            for fc in members:
                a = getattr(fc, name)
                if offsets:
                    parts.append(a[:-1] + base)
                    base += int(a[-1])
                else:
                    parts.append(a)
            if offsets:
                parts.append(np.array([base], dtype=np.int64))
            return np.ascontiguousarray(np.concatenate(parts))
        out.append(FoldedGroup(
            **{f: cat(f, f in ("o1", "o2", "o3", "ow")) for f in _CELL_FIELDS}, grid=members[0],
            b4=np.array([fc.b4 for fc in members], dtype=np.float32),
            width=max(int((fc.n1 + fc.n2).max()) for fc in members) + len(members[0].dims) + 1 + _PAD,
        ))
    return out


def folded_min(grp: FoldedGroup, q: np.ndarray, out: np.ndarray, n_threads: int = 1,
               grad: np.ndarray | None = None) -> np.ndarray:
    """``out = min(out, the group's components)`` for the rows of ``q`` (B, D) inside the
    grid's box (``out`` float32 (B,)), on ``n_threads`` threads (cells split into runs of
    about equal rows); with ``grad`` (float32 (B, D)), the rows whose minimum a component
    of the group improves get that component's gradient. Returns the indices of the rows
    outside the box (not updated)."""
    fc = grp.grid
    B = len(q)
    cell = np.empty(B, dtype=np.int64)
    _cells(q, fc.dims, fc.lo, fc.hi, fc.width, fc.k, fc.stride, cell)
    order = np.empty(B, dtype=np.int64)
    start = np.empty(fc.n_cells + 1, dtype=np.int64)
    n_in = _cell_sort(cell, fc.n_cells, order, start)
    n_threads = max(1, min(n_threads, n_in // 2048))
    cuts = np.searchsorted(start, np.linspace(0, n_in, n_threads + 1)[1:-1])
    runs = np.split(np.arange(fc.n_cells), cuts)

    def run(cells: np.ndarray) -> None:
        if grad is None:  # values: the transposed kernel
            z_rows = max(int(grp.n2.max()), int(grp.n3.max()) + 1)
            _rows_min_lanes(q, order, start, cells, fc.dims, fc.n_cells, grp.n1, grp.n2, grp.n3,
                            grp.o1, grp.o2, grp.o3, grp.a1, grp.b2, grp.b3, grp.ow, grp.w4u,
                            grp.b4, out, np.zeros(grp.width * _BLOCK, dtype=np.float32),
                            np.zeros(z_rows * _BLOCK, dtype=np.float32))
            return
        _rows_min(q, order, start, cells, fc.dims, fc.n_cells, grp.n1, grp.n2, grp.n3, grp.o1,
                  grp.o2, grp.o3, grp.a1, grp.b2, grp.b3, grp.ow, grp.w4u, grp.b4, out, grad,
                  np.zeros(grp.width, dtype=np.float32), np.zeros(grp.width, dtype=np.float32))

    if len(runs) > 1:
        list(_pool(len(runs)).map(run, runs))
    else:
        run(runs[0])
    return np.flatnonzero(cell < 0) if n_in < B else np.zeros(0, dtype=np.int64)


def folded_values(fc: FoldedComponent, q: np.ndarray, n_threads: int = 1) -> np.ndarray:
    """(B,) float32 values of one folded component (NaN outside its box)."""
    out = np.full(len(q), np.inf, dtype=np.float32)
    outside = folded_min(group_components([fc])[0], q, out, n_threads)
    out[outside] = np.nan
    return out


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(n: int) -> ThreadPoolExecutor:
    """A shared pool of ``n`` threads (the kernel releases the GIL)."""
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="nscdf-fold")
    return _POOLS[n]


# ---------------------------------------------------------------- small batches (queries)
#
# A planner's query evaluates the field at a few configurations at a time (its two ends,
# the points of a few sphere-traced rays), where the dense kernel's cost is the hidden
# layers' full products. The packed form below holds every folded group of a field in one
# tuple of flat arrays (a fixed numba type, empty when nothing is folded), and
# :func:`fold_rows_min` evaluates it row by row: the row's cell in each group, then that
# cell's small network per component, with no sorting and no scratch beyond three small
# vectors.


def pack_groups(groups: list[FoldedGroup], dense: tuple[bool, bool]) -> ArgsBox:
    """The groups as one tuple of flat arrays for :func:`fold_rows_min`, held by the
    compiled side (:func:`nscdf._boxed.box_borrowed`: a call unboxes one object, not 23
    arrays): ``(n_groups,
    dense (2,) bool, dim_ptr, dims, lo, hi, width, k, stride, n_cells, x_base, comp_ptr,
    n1, n2, n3, o1, o2, o3, a1, b2, b3, ow, w4u, b4, vlo, vlin, lin_base, feature width, 1 +
    the most undecided layer-3 neurons)``. Group ``g`` reads the
    coordinates ``dims[dim_ptr[g]:dim_ptr[g + 1]]``; its component ``j``'s cell ``c`` is
    entry ``x_base[g] + j * n_cells[g] + c`` of the per-cell arrays, whose offsets are
    rebased into the concatenated weights (its linear bound at ``lin_base[g] + (j *
    n_cells[g] + c) * (r + 1)`` of ``vlin``, r the group's coordinates); ``dense[i]``: the
    kernel's network ``i`` (of the pair the dense kernels take) is not folded and is
    evaluated densely."""
    i64 = lambda parts: np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros(0), dtype=np.int64)
    f64 = lambda parts: np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros(0), dtype=np.float64)
    f32 = lambda parts: np.ascontiguousarray(np.concatenate(parts) if parts else np.zeros(0), dtype=np.float32)

    def offsets(name: str) -> np.ndarray:
        parts, base = [], 0
        for grp in groups:
            a = getattr(grp, name)
            parts.append(a[:-1] + base)
            base += int(a[-1])
        parts.append(np.array([base]))
        return i64(parts)

    grids = [grp.grid for grp in groups]
    dim_ptr = np.concatenate([[0], np.cumsum([len(g.dims) for g in grids])])
    x_base = np.concatenate([[0], np.cumsum([len(grp.n1) for grp in groups])])[:-1]
    comp_ptr = np.concatenate([[0], np.cumsum([len(grp.b4) for grp in groups])])
    return box_borrowed((
        len(groups), np.array(dense, dtype=np.bool_), i64([dim_ptr]), i64([g.dims for g in grids]),
        f64([g.lo for g in grids]), f64([g.hi for g in grids]), f64([g.width for g in grids]),
        i64([g.k for g in grids]), i64([g.stride for g in grids]),
        i64([[g.n_cells for g in grids]]), i64([x_base]), i64([comp_ptr]),
        i64([grp.n1 for grp in groups]), i64([grp.n2 for grp in groups]),
        i64([grp.n3 for grp in groups]), offsets("o1"), offsets("o2"), offsets("o3"),
        f32([grp.a1 for grp in groups]), f32([grp.b2 for grp in groups]),
        f32([grp.b3 for grp in groups]), offsets("ow"), f32([grp.w4u for grp in groups]),
        f32([grp.b4 for grp in groups]), f32([grp.vlo for grp in groups]),
        f64([grp.vlin for grp in groups]),
        i64([np.concatenate([[0], np.cumsum([len(grp.vlin) for grp in groups])])[:-1]]),
        max([grp.width for grp in groups], default=_PAD),
        max([int(grp.n3.max()) for grp in groups], default=0) + 1,
    ))


def empty_pack() -> ArgsBox:
    """The packed form of no folded group (the dense kernels' argument of the same type)."""
    return pack_groups([], (True, True))


@njit(cache=True, nogil=True)
def fold_rows_min(p, fz, out, inside):
    """``out[b]``: the minimum over the packed groups' components ``fz``
    (:func:`pack_groups`) at row ``p[b]`` (float32 (B, D)), as :func:`_rows_min` computes
    a row's values; ``inside[b]`` False (and ``out[b]`` not set) where the row lies outside
    some group's box, which its caller evaluates densely. Returns the number of such rows.

    The components run in the order of their bounds at the row (the larger of the cell's
    constant ``vlo`` and its linear ``vlin`` at the row), lowest first, and stop at the first
    bound that reaches the smallest value so far: no later component can be lower, so the
    minimum is the one evaluating every component gives. A far obstacle's component then
    costs a few multiply-adds (on the quick fields at uniform rows, 80 % of the component
    evaluations of wd's cluttered worlds, of at most 5 in 6, and 54-62 % of sc4's)."""
    (G, _, dim_ptr, dims, glo, ghi, gwidth, gk, gstride, n_cells, x_base, comp_ptr, n1, n2, n3,
     o1, o2, o3, a1, b2, b3, ow, w4u, b4, vlo, vlin, lin_base, width, width3) = fz.args
    f = np.zeros(width, dtype=np.float32)  # features (q, 1, u1, u2); padded reads see zeros
    g = np.zeros(width, dtype=np.float32)
    z3 = np.zeros(width3, dtype=np.float32)  # layer-3 pre-activations
    M = comp_ptr[G]
    cells = np.empty(G, dtype=np.int64)
    key = np.empty(M)  # the components' bounds at the row, ascending
    ent = np.empty(M, dtype=np.int64)  # their per-cell entries
    grp = np.empty(M, dtype=np.int64)  # their groups
    n_out = 0
    for b in range(p.shape[0]):
        ok = True
        for gi in range(G):
            d0 = dim_ptr[gi]
            ci = 0
            for i in range(dim_ptr[gi + 1] - d0):
                x = p[b, dims[d0 + i]]
                if not (glo[d0 + i] <= x <= ghi[d0 + i]):
                    ok = False
                    break
                j = int((x - glo[d0 + i]) / gwidth[d0 + i])
                ci += min(j, gk[d0 + i] - 1) * gstride[d0 + i]
            if not ok:
                break
            cells[gi] = ci
        inside[b] = ok
        if not ok:
            n_out += 1
            continue
        m = 0  # insertion sort by bound (a handful of components)
        for gi in range(G):
            d0 = dim_ptr[gi]
            r = dim_ptr[gi + 1] - d0
            for comp in range(comp_ptr[gi + 1] - comp_ptr[gi]):
                x = x_base[gi] + comp * n_cells[gi] + cells[gi]
                at = lin_base[gi] + (x - x_base[gi]) * (r + 1)
                v = vlin[at + r]  # the cell's linear bound at the row, or its constant one
                for i in range(r):
                    v += vlin[at + i] * p[b, dims[d0 + i]]
                v = max(v, np.float64(vlo[x]))
                t = m
                while t > 0 and key[t - 1] > v:
                    key[t], ent[t], grp[t] = key[t - 1], ent[t - 1], grp[t - 1]
                    t -= 1
                key[t], ent[t], grp[t] = v, x, gi
                m += 1
        best = np.float32(np.inf)
        for t in range(m):
            if key[t] >= best:
                break
            gi, x = grp[t], ent[t]
            d0 = dim_ptr[gi]
            r = dim_ptr[gi + 1] - d0
            for i in range(r):
                f[i] = p[b, dims[d0 + i]]
            f[r] = 1.0
            m1, m2, m3, w2, w3, A1, B2, B3, W4 = _cell_net(x, r, n1, n2, n3, o1, o2, o3, a1, b2,
                                                           b3, ow, w4u)
            comp = (x - x_base[gi]) // n_cells[gi]
            v = b4[comp_ptr[gi] + comp] + _cell_value(f, g, z3, r, m1, m2, m3, w2, w3, A1, B2,
                                                      B3, W4)
            for j in range(r + 1 + m1 + m2):  # the next component's padded reads
                f[j] = 0.0
            best = min(best, v)
        out[b] = best
    return n_out
