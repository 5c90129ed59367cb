"""The learned signed distance field of a world (paper eq. 4) and its safety margin.

:class:`NeuralSCDF` combines one obstacle-family network, evaluated once per obstacle
vector ``g_k`` of the world, and the self-collision network (empty ``g``) by the minimum,
``psi(q) = min(psi_obs(q, g_1), ..., psi_obs(q, g_K), psi_self(q))``. It satisfies
:class:`nscdf.plan.field.DistanceField`; the gradient is that of the minimising
component. Components are ordered: obstacles ``0..K-1`` then self-collision (if given;
one component per coordinate group for a self network with ``groups``, as mr's, whose
SRDF self pairs never cross the two robots: ``psi_self(q) = min(psi_1(q_a), psi_1(q_b))``).

Evaluation has two paths, both without autograd:

* small batches (``B < torch_threshold``): the weights are exported once to numpy with
  the input normalisation folded into the first layer, and the per-obstacle part of the
  first layer (``W1_g g_k + b1``) precomputed, so a forward pass is three matmuls per
  network; the input gradient is a hand-written ReLU backprop
  (``dpsi/dq = A_q^T (m1 * W2^T (m2 * W3^T (m3 * w4))))`` with ``m_i`` the ReLU masks),
  computed only for each configuration's minimising component. The algebra runs compiled
  in numba: values, argmin and gradient of a few configurations in one call, the products
  of up to ``_SMALL_ROWS`` rows per network in the kernel's own loops (skipping the inputs
  the ReLU zeroed; BLAS sgemm repacks the weights on every call) and BLAS beyond, which is
  what a planner's one- and two-configuration queries need; ``small_batch="numpy"`` keeps
  the same algebra in plain numpy (the reference the tests compare with);
* large batches: the same algebra in torch (float32, chunked, ``inference_mode``), with
  an optional intra-op thread count applied only during the call; values of a field with
  a ``box`` (the joint limits) through networks folded over a grid of cells
  (:mod:`nscdf.learn.folded`: per cell only the neurons whose sign the bounds leave open;
  10^5 values 2-4x faster for sc3, sc4 and wd, values with gradients too), built once a
  field has evaluated ``fold_after_rows`` rows in bulk.

The safety margin (:func:`calibrate_margin`) makes ``B(c) = {q : |q - c| <= psi(c) -
margin}`` collision-free with the requested probability on held-out data.

Example:
    >>> obs_model, _ = load_model("results/sc3/models/sphere.safetensors")  # doctest: +SKIP
    >>> self_model, _ = load_model("results/sc3/models/self.safetensors")   # doctest: +SKIP
    >>> field = NeuralSCDF(obs_model, np.array([[0.3, 0.1, 0.2, 0.05]]), self_model)  # doctest: +SKIP
    >>> v, grad = field.value_and_grad(np.zeros((1, 3)))                    # doctest: +SKIP
"""

from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import torch
from numba import njit

from nscdf._stack import empty1, zeros1
from nscdf.learn.folded import (
    FoldedGroup,
    empty_pack,
    fold_component,
    fold_rows_min,
    folded_min,
    group_components,
    pack_groups,
)
from nscdf.learn.margin import MarginCalibration, calibrate_margin
from nscdf.learn.model import SCDFNet, yaw_features
from nscdf.plan._kernels import ball_scan_into, nearest_keys

__all__ = ["MarginCalibration", "NeuralSCDF", "SignedDistanceField", "calibrate_margin"]

logger = logging.getLogger(__name__)


@dataclass
class _NumpyNet:
    """Exported weights of one network with K first-layer offsets.

    Attributes:
        a_q: (A, H, D) first-layer weights acting on q (normalisation folded in): A = 1,
            shared by the K components (obstacle copies), or A = K, one per component (a
            self-collision network over coordinate groups: component k reads group k, the
            other columns are zero).
        a_qt: (A, D, H) the transposes (contiguous).
        c: (K, H) first-layer offsets, one per obstacle vector (or group).
        w2, w2t, b2, w3, w3t, b3: hidden layers (weights (out, in) and transposes).
        w4: (H,) output weights.
        b4: output bias.
    """

    a_q: np.ndarray
    a_qt: np.ndarray
    c: np.ndarray
    w2: np.ndarray
    w2t: np.ndarray
    b2: np.ndarray
    w3: np.ndarray
    w3t: np.ndarray
    b3: np.ndarray
    w4: np.ndarray
    b4: float

    @classmethod
    def export(cls, model: SCDFNet, geoms: np.ndarray, dtype: np.dtype,
               dim: int | None = None, raise_by: float = 0.0) -> _NumpyNet:
        """Fold normalisation into layer 1 and precompute per-obstacle offsets.

        Args:
            model: the network.
            geoms: (K, G) obstacle vectors (G = 0 for self-collision, K = 1; ignored for a
                network with ``groups``, whose K is the number of groups).
            dtype: numpy float dtype of the exported weights.
            dim: configuration dimension of the field (a network with ``groups``; default
                the network's ``dof``).
            raise_by: added to the output bias: every value of the network is raised by it
                (:class:`NeuralSCDF`'s ``network_margins``).
        """
        lin = model.linear_layers()
        w = [m.weight.detach().cpu().double().numpy() for m in lin]
        b = [m.bias.detach().cpu().double().numpy() for m in lin]
        mean = model.in_mean.detach().cpu().double().numpy()
        std = model.in_std.detach().cpu().double().numpy()
        w1 = w[0] / std  # (H, D+G)
        b1 = b[0] - w1 @ mean
        d = model.dof
        geoms = geoms.astype(np.float64)
        if model.features == "base_yaw":  # q0 - s phi(g): an offset per obstacle
            shift, geoms = yaw_features(np.zeros((len(geoms), d)), geoms, model.yaw_sign)
            c = b1[None, :] + geoms @ w1[:, d:].T + shift @ w1[:, :d].T  # (K, H)
        else:
            c = b1[None, :] + geoms @ w1[:, d:].T  # (K, H)
        a_q = w1[None, :, :d]
        if model.groups is not None:  # component k: the network at q[groups[k]]
            dim = d if dim is None else dim
            if max(j for g in model.groups for j in g) >= dim:
                raise ValueError(f"network groups {model.groups} need a configuration of more "
                                 f"than {dim} coordinates")
            a_q = np.zeros((len(model.groups), w1.shape[0], dim))
            for k, g in enumerate(model.groups):
                a_q[k][:, list(g)] = w1[:, :d]
            c = np.repeat(c[:1], len(model.groups), axis=0)
        t = lambda a: np.ascontiguousarray(a, dtype=dtype)
        return cls(
            a_q=t(a_q), a_qt=t(a_q.transpose(0, 2, 1)), c=t(c),
            w2=t(w[1]), w2t=t(w[1].T), b2=t(b[1]),
            w3=t(w[2]), w3t=t(w[2].T), b3=t(b[2]),
            w4=t(w[3][0]), b4=float(b[3][0]) + float(raise_by),
        )

    def forward_single(self, q: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """(D,) -> values (K,) and the pre-activations (z1, z2, z3), each (K, H)."""
        z1 = np.dot(q, self.a_qt) + self.c  # (A, H) + (K, H)
        z2 = np.dot(np.maximum(z1, 0.0), self.w2t)
        z2 += self.b2
        z3 = np.dot(np.maximum(z2, 0.0), self.w3t)
        z3 += self.b3
        return np.dot(np.maximum(z3, 0.0), self.w4) + self.b4, (z1, z2, z3)

    def backward_single(self, cache: tuple[np.ndarray, ...], k: int) -> np.ndarray:
        """Input gradient (D,) of component ``k`` from :meth:`forward_single`'s cache."""
        z1, z2, z3 = cache
        g = np.where(z3[k] > 0.0, self.w4, 0.0)
        g = np.dot(g, self.w3)
        g *= z2[k] > 0.0
        g = np.dot(g, self.w2)
        g *= z1[k] > 0.0
        return np.dot(g, self.a_q[min(k, len(self.a_q) - 1)])

    def _first_layer(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B, K, H) first-layer pre-activations."""
        if len(self.a_qt) == 1:
            return (q @ self.a_qt[0])[:, None, :] + self.c
        a, h = self.a_q.shape[:2]  # one first layer per component, stacked: one product
        return (q @ self.a_q.reshape(a * h, -1).T).reshape(len(q), a, h) + self.c

    def _input_grad(self, g: np.ndarray) -> np.ndarray:
        """(B, K, H) gradients at the first layer's outputs -> (B, K, D) input gradients."""
        if len(self.a_q) == 1:
            return g @ self.a_q[0]
        b, k, _ = g.shape  # per component g_k @ a_q[k], as one block-diagonal product
        return (g.reshape(b, -1) @ scipy.linalg.block_diag(*self.a_q)).reshape(b, k, -1)

    def forward_cached(self, q: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """(B, D) -> values (B, K) and pre-activations (z1, z2, z3), each (B*K, H)."""
        bsz, k = q.shape[0], self.c.shape[0]
        z1 = self._first_layer(q).reshape(bsz * k, -1)
        z2 = np.maximum(z1, 0.0) @ self.w2t
        z2 += self.b2
        z3 = np.maximum(z2, 0.0) @ self.w3t
        z3 += self.b3
        return (np.maximum(z3, 0.0) @ self.w4 + self.b4).reshape(bsz, k), (z1, z2, z3)

    def backward_rows(self, cache: tuple[np.ndarray, ...], rows: np.ndarray) -> np.ndarray:
        """Input gradients (R, D) of the flat rows ``b * K + k`` of the cache."""
        z1, z2, z3 = (z[rows] for z in cache)
        g = np.where(z3 > 0.0, self.w4, 0.0)
        g = g @ self.w3
        g *= z2 > 0.0
        g = g @ self.w2
        g *= z1 > 0.0
        if len(self.a_q) == 1:
            return g @ self.a_q[0]
        return np.einsum("rh,rhd->rd", g, self.a_q[rows % self.c.shape[0]])

    def forward(self, q: np.ndarray, grad: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(B, D) -> values (B, K) and, if ``grad``, gradients (B, K, D)."""
        bsz, k = q.shape[0], self.c.shape[0]
        z1 = self._first_layer(q).reshape(bsz * k, -1)
        h1 = np.maximum(z1, 0.0)
        z2 = h1 @ self.w2t
        z2 += self.b2
        h2 = np.maximum(z2, 0.0)
        z3 = h2 @ self.w3t
        z3 += self.b3
        h3 = np.maximum(z3, 0.0)
        val = (h3 @ self.w4 + self.b4).reshape(bsz, k)
        if not grad:
            return val, None
        g = (z3 > 0) * self.w4
        g = (g @ self.w3) * (z2 > 0)
        g = (g @ self.w2) * (z1 > 0)
        return val, self._input_grad(g.reshape(bsz, k, -1))


@dataclass
class _TorchNet:
    """The same algebra as :class:`_NumpyNet` on torch tensors.

    ``hidden_dtype`` is the dtype of the two hidden ``H x H`` products (the bulk of the
    work): float32, or bfloat16 (fp32 accumulation inside oneDNN; several times faster on
    CPUs with AMX or AVX512-BF16). The first layer, the output layer and the gradient
    back-propagation through the first layer stay float32. ``a_q`` is (A, H, D) as in
    :class:`_NumpyNet`.
    """

    a_q: torch.Tensor
    c: torch.Tensor
    w2: torch.Tensor
    b2: torch.Tensor
    w3: torch.Tensor
    b3: torch.Tensor
    w4: torch.Tensor
    b4: float
    hidden_dtype: torch.dtype = torch.float32

    @classmethod
    def from_numpy(cls, n: _NumpyNet, hidden_dtype: torch.dtype = torch.float32) -> _TorchNet:
        f = lambda a, dt=torch.float32: torch.from_numpy(
            np.ascontiguousarray(a, dtype=np.float32)).to(dt)
        h = hidden_dtype
        return cls(f(n.a_q), f(n.c), f(n.w2, h), f(n.b2, h), f(n.w3, h), f(n.b3, h), f(n.w4),
                   n.b4, h)

    def forward(self, q: torch.Tensor, grad: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, D) float32 -> values (B, K) and, if ``grad``, gradients (B, K, D), float32."""
        bsz, k = q.shape[0], self.c.shape[0]
        h = self.hidden_dtype
        if k == 1:
            z1 = torch.addmm(self.c, q, self.a_q[0].T)  # (B, H), the offset as bias
        elif self.a_q.shape[0] == 1:
            z1 = ((q @ self.a_q[0].T)[:, None, :] + self.c).reshape(bsz * k, -1)
        else:  # one first layer per component (coordinate groups), stacked: one product
            # (B, K*H) whose rows split into the K components (3x faster than a batched one)
            z1 = torch.addmm(self.c.reshape(-1), q,
                             self.a_q.reshape(-1, self.a_q.shape[2]).T).reshape(bsz * k, -1)
        if not grad:  # values only: in-place activations, no pre-activations kept
            x = z1.relu_().to(h)
            x = torch.addmm(self.b2, x, self.w2.T).relu_()
            x = torch.addmm(self.b3, x, self.w3.T).relu_()
            return (torch.mv(x.float(), self.w4) + self.b4).reshape(bsz, k), None
        z2 = torch.addmm(self.b2, torch.relu(z1).to(h), self.w2.T)
        z3 = torch.addmm(self.b3, torch.relu(z2), self.w3.T)
        val = (torch.relu(z3).float() @ self.w4 + self.b4).reshape(bsz, k)
        g = ((z3 > 0) * self.w4).to(h)
        g = (g @ self.w3) * (z2 > 0)
        g = (g @ self.w2).float() * (z1 > 0)
        if self.a_q.shape[0] == 1:
            return val, (g @ self.a_q[0]).reshape(bsz, k, -1)
        # per component g_k @ a_q[k]: one product with the block-diagonal of the a_q[k]
        return val, (g.reshape(bsz, -1) @ torch.block_diag(*self.a_q)).reshape(bsz, k, -1)


_PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}
#: hidden width the torch chunk size is meant for; narrower networks take more rows per chunk
_WIDE = 128
_SMALL_BATCH = ("numba", "numpy")
_FOLD = ("auto", "now", "off")


#: rows (configurations x components) up to which :func:`_nb_values` runs its own loops
#: instead of BLAS: OpenBLAS packs the whole 128 x 128 weight matrix on every sgemm call,
#: which made two rows cost 29 us against 5 us for one (gemv) and 2 us per row at 20
#: (measured, sc4 network); the loops skip the inputs the ReLU zeroed
_SMALL_ROWS = 32


@njit(cache=True, nogil=True)
def _nb_dense_relu(z, wt, b, out):
    """``out = max(z @ wt + b, 0)`` row by row for a few rows ``z`` (R, H_in) >= 0 (ReLU
    outputs): the inner loop runs over the contiguous output columns of ``wt`` (H_in, H_out)
    and rows of ``wt`` whose input is zero are skipped."""
    R, Hi = z.shape
    Ho = wt.shape[1]
    for r in range(R):
        for j in range(Ho):
            out[r, j] = b[j]
        for h in range(Hi):
            x = z[r, h]
            if x > 0:
                for j in range(Ho):
                    out[r, j] += x * wt[h, j]
        for j in range(Ho):
            out[r, j] = max(out[r, j], out.dtype.type(0))


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _nb_dot(x, w):
    """``x @ w`` for two vectors, reassociated so that the sum is vectorised."""
    v = x.dtype.type(0)
    for h in range(x.shape[0]):
        v += x[h] * w[h]
    return v


@njit(cache=True, nogil=True)
def _nb_values(q, a_qt, c, w2t, b2, w3t, b3, w4, b4, out, col0):
    """Values of every (configuration, component) of one network into ``out[:, col0:col0+K]``
    (the algebra of :meth:`_NumpyNet.forward`; BLAS from :data:`_SMALL_ROWS` rows on,
    loops below). ``a_qt`` is (A, D, H): one first layer shared (A = 1) or one per
    component (A = K)."""
    B, K, H = q.shape[0], c.shape[0], c.shape[1]
    D = q.shape[1]
    A = a_qt.shape[0]
    R = B * K
    z = np.empty((R, H), dtype=c.dtype)
    if R <= _SMALL_ROWS:
        qa = np.zeros(H, dtype=c.dtype)
        for b in range(B):
            for k in range(K):
                if k < A:  # a first layer of its own (else component 0's, shared)
                    for h in range(H):
                        qa[h] = 0
                    for d in range(D):  # inner loops over contiguous columns (vectorised)
                        x = q[b, d]
                        for h in range(H):
                            qa[h] += x * a_qt[k, d, h]
                for h in range(H):
                    z[b * K + k, h] = max(qa[h] + c[k, h], 0.0)
        z2 = np.empty((R, w2t.shape[1]), dtype=c.dtype)
        _nb_dense_relu(z, w2t, b2, z2)
        z3 = np.empty((R, w3t.shape[1]), dtype=c.dtype)
        _nb_dense_relu(z2, w3t, b3, z3)
        for b in range(B):
            for k in range(K):
                out[b, col0 + k] = _nb_dot(z3[b * K + k], w4) + b4
        return
    for a in range(A):
        qa = np.dot(q, a_qt[a])
        for b in range(B):
            for k in range(a, K if A == 1 else a + 1):
                for h in range(H):
                    x = qa[b, h] + c[k, h]
                    z[b * K + k, h] = max(x, 0.0)
    z = np.dot(z, w2t)
    for r in range(B * K):
        for h in range(H):
            x = z[r, h] + b2[h]
            z[r, h] = max(x, 0.0)
    z = np.dot(z, w3t)
    for r in range(B * K):
        for h in range(H):
            x = z[r, h] + b3[h]
            z[r, h] = max(x, 0.0)
    v = np.dot(z, w4)
    for b in range(B):
        for k in range(K):
            out[b, col0 + k] = v[b * K + k] + b4


@njit(cache=True, nogil=True)
def _nb_grads(q, rows, comp, a_q, a_qt, c, w2, w2t, b2, w3, w3t, b3, w4, grad):
    """Input gradient of component ``comp[i]`` at configuration ``rows[i]`` into
    ``grad[rows[i]]`` (forward again for those rows only, then the ReLU backprop); ``a_q``
    (A, H, D) and ``a_qt`` (A, D, H) as in :func:`_nb_values`."""
    R, H, D = rows.shape[0], c.shape[1], q.shape[1]
    A = a_qt.shape[0]
    qs = np.empty((R, D), dtype=q.dtype)
    for i in range(R):
        qs[i] = q[rows[i]]
    if A == 1:
        z1 = np.dot(qs, a_qt[0])
    else:
        z1 = np.zeros((R, H), dtype=q.dtype)
        for i in range(R):
            for d in range(D):
                x = qs[i, d]
                for h in range(H):
                    z1[i, h] += x * a_qt[comp[i], d, h]
    for i in range(R):
        for h in range(H):
            z1[i, h] += c[comp[i], h]
    z2 = np.dot(np.maximum(z1, 0), w2t)
    for i in range(R):
        for h in range(H):
            z2[i, h] += b2[h]
    z3 = np.dot(np.maximum(z2, 0), w3t)
    g = np.empty((R, H), dtype=q.dtype)
    for i in range(R):
        for h in range(H):
            g[i, h] = w4[h] if z3[i, h] + b3[h] > 0 else 0
    g = np.dot(g, w3)
    for i in range(R):
        for h in range(H):
            if z2[i, h] <= 0:
                g[i, h] = 0
    g = np.dot(g, w2)
    for i in range(R):
        for h in range(H):
            if z1[i, h] <= 0:
                g[i, h] = 0
    if A == 1:
        gq = np.dot(g, a_q[0])
        for i in range(R):
            grad[rows[i]] = gq[i]
        return
    for i in range(R):
        for d in range(D):
            v = q.dtype.type(0)
            for h in range(H):
                v += g[i, h] * a_q[comp[i], h, d]
            grad[rows[i], d] = v


@njit(cache=True, nogil=True)
def _nb_min(p, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """(R, D) -> (R,) float64 min over the components of one or two networks (the second
    only if ``two``): the combined field of :meth:`NeuralSCDF.__call__`. With folded groups
    in ``fz`` (:func:`nscdf.learn.folded.pack_groups`; :meth:`NeuralSCDF.fold_small_batches`)
    their networks are evaluated through their cells (:func:`nscdf.learn.folded.fold_rows_min`),
    the others densely, and a row outside some group's box densely throughout."""
    R = p.shape[0]
    out = np.empty(R)
    if fz.args[0] == 0:
        _nb_min_dense(p, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32,
                      w42, b42, two, True, True, out)
        return out
    fv = np.empty(R, dtype=np.float32)
    inside = np.empty(R, dtype=np.bool_)
    n_out = fold_rows_min(p, fz, fv, inside)
    for i in range(R):
        out[i] = fv[i] if inside[i] else np.inf
    dense = fz.args[1]
    if dense[0] or (two and dense[1]):  # networks that did not fold
        dv = np.empty(R)
        _nb_min_dense(p, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32,
                      w42, b42, two, dense[0], dense[1], dv)
        for i in range(R):
            out[i] = min(out[i], dv[i])
    if n_out:
        rows = np.flatnonzero(~inside)
        sub = np.empty((rows.shape[0], p.shape[1]), dtype=p.dtype)
        for j in range(rows.shape[0]):
            sub[j] = p[rows[j]]
        dv = np.empty(rows.shape[0])
        _nb_min_dense(sub, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32,
                      w42, b42, two, True, True, dv)
        for j in range(rows.shape[0]):
            out[rows[j]] = dv[j]
    return out


@njit(cache=True, nogil=True)
def _nb_min_dense(p, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42,
                  two, use1, use2, out):
    """``out`` (R,) float64: the min over the components of the first network (if ``use1``)
    and of the second (if ``two`` and ``use2``), dense; inf where neither is used."""
    k1 = c1.shape[0] if use1 else 0
    m = k1 + (c2.shape[0] if two and use2 else 0)
    if m == 0:
        out[:] = np.inf
        return
    vals = np.empty((p.shape[0], m), dtype=c1.dtype)
    if use1:
        _nb_values(p, a1, c1, w21, b21, w31, b31, w41, b41, vals, 0)
    if two and use2:
        _nb_values(p, a2, c2, w22, b22, w32, b32, w42, b42, vals, k1)
    for i in range(p.shape[0]):
        out[i] = vals[i].min()


@njit(cache=True, nogil=True)
def _nb_add_rows(coef, mask, w, out):
    """``out += sum_j coef[j] * w[j, :]`` over the rows with ``mask[j] > 0`` (a ReLU's
    active units): each added row is contiguous, and inactive rows are skipped."""
    for j in range(w.shape[0]):
        if mask[j] > 0:
            v = coef[j]
            for h in range(w.shape[1]):
                out[h] += v * w[j, h]


@njit(cache=True, nogil=True)
def _nb_backprop_row(x, k, a_qt, c, w2t, b2, w3t, b3, w2, w3, w4, grad_row):
    """Input gradient of component ``k`` of one network at one configuration ``x`` (D,)
    into ``grad_row``: the forward pass again (pre-activations kept), then the ReLU
    back-propagation, every product over the active units only (:func:`_nb_add_rows`);
    ``a_qt`` (A, D, H) as in :func:`_nb_values`."""
    H = a_qt.shape[2]
    D = x.shape[0]
    at = a_qt[k if a_qt.shape[0] > 1 else 0]
    z1 = c[k].copy()
    for d in range(D):
        xd = x[d]
        for h in range(H):
            z1[h] += xd * at[d, h]
    z2 = b2.copy()
    _nb_add_rows(z1, z1, w2t, z2)  # forward: the inputs are the active pre-activations
    z3 = b3.copy()
    _nb_add_rows(z2, z2, w3t, z3)
    g2 = np.zeros(w2t.shape[1], dtype=c.dtype)
    _nb_add_rows(w4, z3, w3, g2)  # backward: d value / d z3 = w4 where z3 > 0
    g1 = np.zeros(H, dtype=c.dtype)
    _nb_add_rows(g2, z2, w2, g1)
    for d in range(D):
        v = c.dtype.type(0)
        for h in range(H):
            if z1[h] > 0:
                v += g1[h] * at[d, h]
        grad_row[d] = v


@njit(cache=True, nogil=True)
def _nb_value_grad(q, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42,
                   b42, two, w21f, w31f, w22f, w32f):
    """Small batches (B, D): the combined value (min over the components of one or two
    networks) and the gradient of each row's minimising component, in one call;
    ``w2*f``, ``w3*f`` are the hidden weights in (out, in) layout. Returns ``(values (B,),
    gradients (B, D))`` in the networks' dtype."""
    B, D = q.shape
    k1 = c1.shape[0]
    m = k1 + (c2.shape[0] if two else 0)
    vals = np.empty((B, m), dtype=c1.dtype)
    _nb_values(q, a1, c1, w21, b21, w31, b31, w41, b41, vals, 0)
    if two:
        _nb_values(q, a2, c2, w22, b22, w32, b32, w42, b42, vals, k1)
    out = np.empty(B, dtype=c1.dtype)
    grad = np.empty((B, D), dtype=c1.dtype)
    for b in range(B):
        j = 0
        for i in range(1, m):
            if vals[b, i] < vals[b, j]:
                j = i
        out[b] = vals[b, j]
        if j < k1:
            _nb_backprop_row(q[b], j, a1, c1, w21, b21, w31, b31, w21f, w31f, w41, grad[b])
        else:
            _nb_backprop_row(q[b], j - k1, a2, c2, w22, b22, w32, b32, w22f, w32f, w42, grad[b])
    return out, grad


@njit(cache=True, nogil=True)
def _nb_on_rays(a, u, t, act, na, a1, c1, w21, b21, w31, b31, w41, b41,
                a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """Field values (float64) at ``a[i] + t[i] u[i]`` for the rays ``i = act[:na]``, the
    points cast to the networks' dtype as the field's own input check does."""
    d = a.shape[1]
    p = np.empty((na, d), dtype=c1.dtype)
    for j in range(na):
        i = act[j]
        for k in range(d):
            p[j, k] = a[i, k] + t[i] * u[i, k]
    return _nb_min(p, a1, c1, w21, b21, w31, b31, w41, b41,
                   a2, c2, w22, b22, w32, b32, w42, b42, two, fz)


@njit(cache=True, nogil=True)
def _nb_trace(a, direction, goal_t, active, margin, eps, max_steps, r0, use_r0,
              a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """Sphere tracing of segments ``a + t direction``, ``t`` in ``[0, goal_t]``, for the
    rows in ``active``; step for step the algorithm of
    :func:`nscdf.plan.tracing.segments_free` (same batches, same float32 field values), in
    one call. With ``use_r0`` the first step takes the field values at the starts from
    ``r0`` instead of evaluating them. Returns ``(free (S,) bool, field evaluations)``."""
    n = a.shape[0]
    free = np.zeros(n, dtype=np.bool_)
    t = np.zeros(n)
    act = active.copy()
    na = act.shape[0]
    n_evals = 0
    for step in range(max_steps):
        if na == 0:
            break
        if step == 0 and use_r0:
            r = np.empty(na)
            for j in range(na):
                r[j] = r0[act[j]]
        else:
            r = _nb_on_rays(a, direction, t, act, na, a1, c1, w21, b21, w31, b31, w41, b41,
                            a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
            n_evals += na
        keep = 0
        for j in range(na):
            i = act[j]
            rj = r[j] - margin
            if rj < eps:
                continue
            if goal_t[i] - t[i] <= rj:
                free[i] = True
                continue
            t[i] += rj
            act[keep] = i
            keep += 1
        na = keep
    return free, n_evals


@njit(cache=True, nogil=True)
def _nb_chains(a, u, goal_t, start_r, margin, step_fraction, eps, max_balls,
               a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """Ball chains along segments ``a + t u`` (the algorithm of
    :func:`nscdf.plan.tracing.trace_chains`, same batches and float32 values, one call).
    ``start_r`` caps the first radius (``inf``: no cap). Returns ``(ok (S,), t_of_ball
    (S, max_balls), r_of_ball (S, max_balls), n_balls (S,))``."""
    n = a.shape[0]
    ok = np.zeros(n, dtype=np.bool_)
    tb = np.zeros((n, max_balls))
    rb = np.zeros((n, max_balls))
    nb = np.zeros(n, dtype=np.int64)
    t = np.zeros(n)
    act = np.arange(n)
    na = n
    for step in range(max_balls):
        if na == 0:
            break
        r = _nb_on_rays(a, u, t, act, na, a1, c1, w21, b21, w31, b31, w41, b41,
                        a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
        keep = 0
        for j in range(na):
            i = act[j]
            rj = r[j] - margin
            if step == 0:
                rj = min(rj, start_r[i])
            if not rj > eps:
                continue
            tb[i, nb[i]] = t[i]
            rb[i, nb[i]] = rj
            nb[i] += 1
            if t[i] + rj > goal_t[i]:
                ok[i] = True
                continue
            t[i] += step_fraction * rj
            act[keep] = i
            keep += 1
        na = keep
    return ok, tb, rb, nb


@njit(cache=True, nogil=True)
def _nb_trace_links(ends, fv, which, ids, centres, radii, lower, upper, margin, eps, max_steps,
                    a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """Sphere trace the query links ``ends[which[s]] -> centres[ids[s]]`` in one batch, as
    :func:`nscdf.plan.tracing.segments_free` with ``end_radius = radii[ids]`` (tracing stops
    at the target ball) and ``start_value = fv[which]`` (the ends' field values); a centre
    outside the limits fails (the ends are inside, validated). Returns ``(free (S,), field
    evaluations)``."""
    n, d = ids.shape[0], ends.shape[1]
    a = np.empty((n, d))
    u = np.empty((n, d))
    goal_t = np.empty(n)
    r0 = np.empty(n)
    active = np.empty(n, dtype=np.int64)
    na = 0
    for s in range(n):
        i, c = which[s], ids[s]
        inside = True
        length = 0.0
        for j in range(d):
            a[s, j] = ends[i, j]
            x = centres[c, j] - ends[i, j]
            u[s, j] = x
            length += x * x
            inside = inside and lower[j] <= centres[c, j] <= upper[j]
        length = math.sqrt(length)
        scale = length if length > 0 else 1.0
        for j in range(d):
            u[s, j] /= scale
        goal_t[s] = max(length - max(radii[c], 0.0), 0.0)
        r0[s] = fv[i]
        if inside:  # the end is inside the box, so is the segment
            active[na] = s
            na += 1
    return _nb_trace(a, u, goal_t, active[:na], margin, eps, max_steps, r0, True,
                     a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz)


@njit(cache=True, nogil=True)
def _nb_lazy_links(ends, fv, table, cand, n_cand, deferred, w, bound, centres, radii, lower,
                   upper, margin, eps, max_steps, a1, c1, w21, b21, w31, b31, w41, b41,
                   a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """The lazy link search of a PBRM query in one call (the loop of
    :meth:`nscdf.plan.PBRMPlanner._lazy_links`): ``cand[i, :n_cand[i]]`` are end i's
    candidate vertices with link lengths ``w``, untested where ``deferred[i]`` (else known
    free); ``table`` the all-pairs distances; ``bound`` the direct link's length (inf:
    none). Returns ``(status (2, K) int8: 1 free, -1 blocked, 0 untested; field
    evaluations)``."""
    K = cand.shape[1]
    status = np.zeros((2, K), dtype=np.int8)
    for i in range(2):
        if not deferred[i]:
            status[i, : n_cand[i]] = 1
    n_evals = 0
    which = np.empty(2, dtype=np.int64)
    ids = np.empty(2, dtype=np.int64)
    pos = np.empty(2, dtype=np.int64)
    while True:
        best, bs, bg = np.inf, -1, -1
        for a in range(n_cand[0]):
            if status[0, a] < 0:
                continue
            row = table[cand[0, a]]
            for b in range(n_cand[1]):
                if status[1, b] < 0:
                    continue
                c = row[cand[1, b]] + w[0, a] + w[1, b]
                if c < best:
                    best, bs, bg = c, a, b
        if bs < 0 or not best < bound:
            break
        n = 0
        for i, j in ((0, bs), (1, bg)):
            if status[i, j] == 0:
                which[n], ids[n], pos[n] = i, cand[i, j], j
                n += 1
        if n == 0:  # both links of the cheapest combination are free: decided
            return status, n_evals
        free, ne = _nb_trace_links(ends, fv, which[:n], ids[:n], centres, radii, lower, upper,
                                   margin, eps, max_steps, a1, c1, w21, b21, w31, b31, w41,
                                   b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
        n_evals += ne
        for t in range(n):
            status[which[t], pos[t]] = 1 if free[t] else -1
    if bound == np.inf:  # undecided: every remaining link, for the caller's fall-backs
        n = 0
        for i in range(2):
            for j in range(n_cand[i]):
                n += status[i, j] == 0
        if n:
            wh = np.empty(n, dtype=np.int64)
            idn = np.empty(n, dtype=np.int64)
            ps = np.empty(n, dtype=np.int64)
            n = 0
            for i in range(2):
                for j in range(n_cand[i]):
                    if status[i, j] == 0:
                        wh[n], idn[n], ps[n] = i, cand[i, j], j
                        n += 1
            free, ne = _nb_trace_links(ends, fv, wh, idn, centres, radii, lower, upper, margin,
                                       eps, max_steps, a1, c1, w21, b21, w31, b31, w41, b41,
                                       a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
            n_evals += ne
            for t in range(n):
                status[wh[t], ps[t]] = 1 if free[t] else -1
    return status, n_evals


@njit(cache=True, nogil=True)
def _nb_connect(ends, lower, upper, centres, centres_t, radii, alive, k, tol, checked, trace,
                margin, eps, max_steps, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz):
    """The connect step of a PBRM query (:meth:`NeuralSCDF.connect_ends`) in one call:
    the field at both ends, their effective radii (field - margin, capped by the joint
    box), the roadmap balls each end's ball intersects (:func:`nscdf.plan._kernels.ball_scan_into`
    over ``centres_t``, the (D, m) transpose of ``centres``)
    and, for an end that intersects none, its ``k`` nearest candidates: for an end of
    positive radius the live centres, whose segments are sphere traced (:func:`_nb_trace`,
    both ends in one batch, unless ``trace`` is False: the caller's lazy search then traces
    only the links it needs); for a hybrid end (radius <= 0, or ``checked``: ball of radius
    0) the nearest live ball surfaces, left to the caller's conventional checker.

    Returns ``(values (2,), radii (2,), dist (2, m), links (2, m), n_links (2,),
    tried (2, k), n_tried (2,), free (S,), field evaluations)``; the rows of ``free`` are
    the tried centres of the traced ends, the start's first."""
    d = ends.shape[1]
    m = centres.shape[0]
    p = np.empty((2, d), dtype=c1.dtype)
    for i in range(2):
        for j in range(d):
            p[i, j] = ends[i, j]
    fv = _nb_min(p, a1, c1, w21, b21, w31, b31, w41, b41, a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
    r_end = np.empty(2)
    for i in range(2):
        r = fv[i] - margin
        for j in range(d):
            r = min(r, ends[i, j] - lower[j], upper[j] - ends[i, j])
        r_end[i] = r
    dist = np.empty((2, m))
    links = np.zeros((2, m), dtype=np.int64)
    n_links = np.full(2, -1, dtype=np.int64)
    kk = min(k, m)
    tried = np.zeros((2, max(kk, 0)), dtype=np.int64)
    n_tried = np.zeros(2, dtype=np.int64)
    free = np.zeros(0, dtype=np.bool_)
    hybrid = zeros1(2, np.bool_)  # scratch on the stack (nscdf._stack)
    key = empty1(m, np.float64)
    for i in range(2):
        hybrid[i] = checked or not r_end[i] > 0
        di = dist[i]
        n_links[i] = ball_scan_into(centres_t, radii, alive, ends[i],
                                    0.0 if hybrid[i] else r_end[i], tol, di, links[i])
        if n_links[i] == 0 and kk > 0:
            for j in range(m):
                if not alive[j]:
                    key[j] = np.inf
                elif hybrid[i]:
                    key[j] = di[j] - radii[j]  # ball surfaces, hybrid vertices included
                else:
                    key[j] = di[j] if radii[j] > 0 else np.inf
            near = nearest_keys(key, kk)
            n_tried[i] = near.shape[0]
            tried[i, : near.shape[0]] = near
    n_rays = (0 if hybrid[0] else n_tried[0]) + (0 if hybrid[1] else n_tried[1])
    if n_rays == 0 or not trace:
        return fv, r_end, dist, links, n_links, tried, n_tried, free, 0
    which = np.empty(n_rays, dtype=np.int64)
    ids = np.empty(n_rays, dtype=np.int64)
    s = 0
    for i in range(2):
        for t in range(0 if hybrid[i] else n_tried[i]):
            which[s] = i
            ids[s] = tried[i, t]
            s += 1
    free, n_evals = _nb_trace_links(ends, fv, which, ids, centres, radii, lower, upper, margin,
                                    eps, max_steps, a1, c1, w21, b21, w31, b31, w41, b41,
                                    a2, c2, w22, b22, w32, b32, w42, b42, two, fz)
    return fv, r_end, dist, links, n_links, tried, n_tried, free, n_evals


class NeuralSCDF:
    """Learned SCDF of one world: min over obstacle copies and self-collision (eq. 4).

    Args:
        obstacle_model: network of the obstacle family, or None (self-collision only).
        obstacles: (K, G) obstacle vectors of the world (K may be 0).
        self_model: self-collision network (``n_geom == 0``), or None. A network with
            ``groups`` (mr: one robot over its two joints) is evaluated on each group of the
            configuration's coordinates, one component per group.
        margin: calibrated safety margin delta (>= 0).
        network_margins: ``(obstacle network's, self network's)`` own calibrated margins,
            each in ``[0, margin]``, or None (default: the networks' values as trained, one
            margin for all). Each network's values are raised by ``margin`` minus its own
            margin, so the radius ``field(q) - margin`` of a ball is the smallest over the
            components of the value minus that network's margin: every network keeps its
            own calibrated guarantee, and the balls next to the configurations the network
            with the smaller margin bounds (self-collision, in every system here) are
            larger. Values, gradients and :meth:`components` are those of the raised
            networks; their zero level set is no longer the networks' boundary, the radius
            is what the field means (:func:`~nscdf.learn.world_field.load_world_field`,
            ``margins="each"``).
        dtype: numpy dtype of the small-batch path and of all outputs: float32 (default,
            the precision of the trained weights; fastest) or float64.
        torch_threshold: batches at least this large use the torch path.
        torch_threads: intra-op threads for the torch path (None: torch's setting).
        chunk: rows per torch chunk of a 128-wide network (bounds memory; small chunks keep
            the activations in cache; a 32-wide network takes 4x as many); default 2048 for
            fp32, 8192 for bf16 (measured best on 2 cores).
        large_batch_precision: ``"fp32"`` (default) or ``"bf16"``: dtype of the hidden
            products on the torch path (batches of at least ``torch_threshold``). bf16 is
            an opt-in throughput mode (values differ from fp32 by about 1e-2 relative;
            ``nscdf bench field`` reports the deviation); small batches, which planners
            use, are always exact float32/float64.
        small_batch: ``"numba"`` (default: one compiled call per network) or ``"numpy"``
            (the same algebra op by op) for batches below ``torch_threshold``.
        box: ``(lower, upper)`` of the configurations (the joint limits;
            :func:`~nscdf.learn.world_field.load_world_field` passes the system's), needed to
            fold the networks over cells (:mod:`nscdf.learn.folded`).
        fold: large batches through folded cells: ``"auto"`` (default: folded once the field
            has evaluated ``fold_after_rows`` rows in calls of at least ``torch_threshold``
            rows, values or gradients; the build costs about 1 s and saves about 0.5 us per
            row, so it pays for bulk use only: a roadmap build evaluates about 10^5 rows
            in bulk and is faster dense), ``"now"`` (fold in the constructor) or ``"off"``.
            Large-batch gradients (:meth:`value_and_grad`) use the fold once it is built.
        fold_after_rows: bulk rows after which ``"auto"`` folds (default 10^6: ten calls of
            10^5).
        fold_cells: cell budget per network component (default 1296: 10^3 cells for three
            joints, 6^4 for four, 36^2 for two).
        fold_min_gain: a network is folded only if its dense multiply-adds per row are at
            least this multiple of the folded ones (the lowest, mr's obstacle network,
            gains 3.8x and is still 1.9x faster folded).
        fold_max_mb: memory budget of the folded cells of all networks (sc4's obstacle
            network takes about 19 MB per obstacle on 6^4 cells, sc3's 5 MB on 10^3); a
            network that would exceed it stays dense.

    Attributes:
        dim: configuration dimension D.
        margin: safety margin delta.
        network_margins: the networks' own margins, or None (see the argument).
        n_components: M = K + the self network's components (1, or its number of
            coordinate groups).
    """

    def __init__(
        self,
        obstacle_model: SCDFNet | None,
        obstacles: np.ndarray | None,
        self_model: SCDFNet | None = None,
        margin: float = 0.0,
        dtype: type = np.float32,
        torch_threshold: int = 1000,
        torch_threads: int | None = None,
        chunk: int | None = None,
        large_batch_precision: str = "fp32",
        small_batch: str = "numba",
        box: tuple[np.ndarray, np.ndarray] | None = None,
        fold: str = "auto",
        fold_cells: int = 1296,
        fold_min_gain: float = 2.5,
        fold_max_mb: float = 512.0,
        fold_after_rows: int = 1_000_000,
        network_margins: tuple[float, float] | None = None,
    ) -> None:
        if obstacle_model is None and self_model is None:
            raise ValueError("need at least one of obstacle_model and self_model")
        if not (math.isfinite(margin) and margin >= 0.0):
            raise ValueError(f"margin must be finite and >= 0, got {margin}")
        raise_by = (0.0, 0.0)
        if network_margins is not None:
            own = tuple(float(x) for x in network_margins)
            if len(own) != 2 or not all(math.isfinite(x) and 0.0 <= x <= margin for x in own):
                raise ValueError(f"network_margins must be two finite margins in [0, margin = "
                                 f"{margin}] (obstacle network's, self network's), got "
                                 f"{network_margins}")
            raise_by = (margin - own[0], margin - own[1])
        #: ``(obstacle network's, self network's)`` own margins, or None (one margin)
        self.network_margins = None if network_margins is None else own
        if large_batch_precision not in _PRECISIONS:
            raise ValueError(f"unknown large_batch_precision {large_batch_precision!r}; "
                             f"choose one of {sorted(_PRECISIONS)}")
        if small_batch not in _SMALL_BATCH:
            raise ValueError(f"unknown small_batch {small_batch!r}; choose one of {list(_SMALL_BATCH)}")
        if fold not in _FOLD:
            raise ValueError(f"unknown fold {fold!r}; choose one of {list(_FOLD)}")
        if fold_cells < 1 or not fold_min_gain > 0 or not fold_max_mb >= 0:
            raise ValueError(f"fold_cells must be >= 1, fold_min_gain > 0 and fold_max_mb >= 0, "
                             f"got {fold_cells}, {fold_min_gain}, {fold_max_mb}")
        self.large_batch_precision = large_batch_precision
        self.small_batch = small_batch
        self.margin = float(margin)
        self.dtype = np.dtype(dtype)
        self.torch_threshold = int(torch_threshold)
        self.torch_threads = torch_threads
        self.chunk = int(chunk) if chunk else (2048 if large_batch_precision == "fp32" else 8192)
        # a self network over coordinate groups (mr: one robot) reads a larger configuration
        grouped = self_model is not None and self_model.groups is not None
        dims = {m.dof for m in (obstacle_model, self_model) if m is not None and not (
            m is self_model and grouped)}
        if grouped and not dims:  # self-collision only: the coordinates the groups cover
            dims = {1 + max(j for g in self_model.groups for j in g)}
        if len(dims) != 1:
            raise ValueError(f"obstacle and self models have different dof: {sorted(dims)}")
        self.dim = dims.pop()
        self._nets: list[_NumpyNet] = []
        k = 0
        if obstacle_model is not None:
            g = np.zeros((0, obstacle_model.n_geom)) if obstacles is None else obstacles
            g = np.asarray(g, dtype=np.float64)
            if g.ndim == 1 and obstacle_model.n_geom > 0 and g.size == obstacle_model.n_geom:
                g = g[None, :]
            if g.ndim != 2 or g.shape[1] != obstacle_model.n_geom:
                raise ValueError(f"obstacles must have shape (K, {obstacle_model.n_geom}), "
                                 f"got {g.shape}")
            if not np.all(np.isfinite(g)):
                raise ValueError("obstacles contain NaN or inf")
            k = g.shape[0]
            if k:
                self._nets.append(_NumpyNet.export(obstacle_model, g, self.dtype,
                                                   raise_by=raise_by[0]))
        elif obstacles is not None and np.asarray(obstacles).size:
            raise ValueError("obstacles given but no obstacle_model")
        if self_model is not None:
            if self_model.n_geom != 0:
                raise ValueError(f"self_model must have n_geom = 0, got {self_model.n_geom}")
            self._nets.append(_NumpyNet.export(self_model, np.zeros((1, 0)), self.dtype,
                                               dim=self.dim, raise_by=raise_by[1]))
        if not self._nets:
            raise ValueError("the field has no components (no obstacles and no self model)")
        self.n_obstacles = k
        self.n_components = k + (self._nets[-1].c.shape[0] if self_model is not None else 0)
        self._torch_nets = [_TorchNet.from_numpy(n, _PRECISIONS[large_batch_precision])
                            for n in self._nets]
        # the (one or two) networks as flat kernel arguments of _nb_min / _nb_trace
        pair = (self._nets * 2)[:2]
        self._kernel_nets = tuple(
            x for n in pair for x in (n.a_qt, n.c, n.w2t, n.b2, n.w3t, n.b3, n.w4, n.b4)
        ) + (len(self._nets) == 2,)
        self._kernel_hidden = tuple(x for n in pair for x in (n.w2, n.w3))  # (out, in) layout
        #: the folded groups of the small-batch kernels (none until fold_small_batches)
        self._kernel_fold = empty_pack()
        #: seconds spent folding the networks (fold, fold_small_batches)
        self.fold_seconds = 0.0
        self.box = None
        if box is not None:
            lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in box)
            if lo.shape != (self.dim,) or hi.shape != (self.dim,) or not (
                    np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
                raise ValueError(f"box must be two finite ({self.dim},) arrays with upper > "
                                 f"lower, got {lo} and {hi}")
            self.box = (lo, hi)
        self.fold_mode, self.fold_cells, self.fold_min_gain = fold, int(fold_cells), float(fold_min_gain)
        self.fold_max_mb = float(fold_max_mb)
        #: per network its folded components, or None (dense); None until folded
        self.folded: list[list | None] | None = None
        self._fold_groups: list[FoldedGroup] = []
        self.fold_after_rows = int(fold_after_rows)
        self._bulk_rows = 0
        if fold == "now" and self.box is not None:
            self.fold()

    # ------------------------------------------------------------------ evaluation

    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=self.dtype)
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"q must have shape (B, {self.dim}), got {q.shape}")
        if not np.isfinite(q).all():
            raise ValueError("q contains NaN or inf")
        return q

    def _numpy_components(self, q: np.ndarray, grad: bool):
        if len(self._nets) == 1:
            return self._nets[0].forward(q, grad)
        outs = [n.forward(q, grad) for n in self._nets]
        vals = np.concatenate([o[0] for o in outs], axis=1)
        grads = np.concatenate([o[1] for o in outs], axis=1) if grad else None
        return vals, grads

    def _torch_components(self, q: np.ndarray, grad: bool, nets: list[int] | None = None):
        old = torch.get_num_threads()
        if self.torch_threads and self.torch_threads != old:
            torch.set_num_threads(self.torch_threads)
        try:
            qt = torch.from_numpy(np.ascontiguousarray(q, dtype=np.float32))
            vals, grads = [], []
            with torch.inference_mode():
                for n in (self._torch_nets if nets is None else [self._torch_nets[i] for i in nets]):
                    # the same activation memory per chunk: a narrow network (self-collision,
                    # 32 hidden) takes 4x the rows, which cut its time over 10^5 values from
                    # 10 to 6 ms (per-call overhead of small products)
                    step = self.chunk * max(1, _WIDE // n.c.shape[1])
                    outs = [n.forward(qt[s : s + step], grad) for s in range(0, qt.shape[0], step)]
                    vals.append(torch.cat([o[0] for o in outs]))
                    if grad:
                        grads.append(torch.cat([o[1] for o in outs]))
            v = torch.cat(vals, dim=1).numpy().astype(self.dtype, copy=False)
            g = torch.cat(grads, dim=1).numpy().astype(self.dtype, copy=False) if grad else None
        finally:
            if self.torch_threads and self.torch_threads != old:
                torch.set_num_threads(old)
        return v, g

    def _components(self, q: np.ndarray, grad: bool):
        if q.shape[0] >= self.torch_threshold:
            return self._torch_components(q, grad)
        return self._numpy_components(q, grad)

    def _numba_values(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B, M) component values, one compiled call per network."""
        out = np.empty((q.shape[0], self.n_components), dtype=self.dtype)
        col = 0
        for n in self._nets:
            _nb_values(q, n.a_qt, n.c, n.w2t, n.b2, n.w3t, n.b3, n.w4, n.b4, out, col)
            col += n.c.shape[0]
        return out

    def _value_and_grad_numba(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values of all components, gradients of each row's minimiser only (one fused
        call for a few rows, else a values call and a gradients call per network)."""
        if q.shape[0] * self.n_components <= _SMALL_ROWS:
            (w21, w31, w22, w32) = self._kernel_hidden
            return _nb_value_grad(q, *self._kernel_nets, w21, w31, w22, w32)
        vals = self._numba_values(q)
        win = vals.argmin(axis=1)
        grad = np.empty(q.shape, dtype=self.dtype)
        start = 0
        for n in self._nets:
            k = n.c.shape[0]
            sel = np.flatnonzero((win >= start) & (win < start + k))
            if sel.size:
                _nb_grads(q, sel, win[sel] - start, n.a_q, n.a_qt, n.c, n.w2, n.w2t, n.b2,
                          n.w3, n.w3t, n.b3, n.w4, grad)
            start += k
        return vals[np.arange(q.shape[0]), win], grad

    def _value_and_grad_single(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fast path for one configuration: forward every network, backprop only the
        minimising component."""
        best = None
        for net in self._nets:
            v, cache = net.forward_single(q)
            k = int(v.argmin())
            if best is None or v[k] < best[0]:
                best = (v[k], net, cache, k)
        val, net, cache, k = best
        return np.array([val]), net.backward_single(cache, k)[None, :]

    def _value_and_grad_numpy(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Small batches: forward all components, backprop only each row's minimiser."""
        outs = [net.forward_cached(q) for net in self._nets]
        vals = outs[0][0] if len(outs) == 1 else np.concatenate([o[0] for o in outs], axis=1)
        win = vals.argmin(axis=1)
        rows = np.arange(q.shape[0])
        grad = np.empty(q.shape, dtype=self.dtype)
        start = 0
        for net, (v, cache) in zip(self._nets, outs, strict=True):
            k = v.shape[1]
            sel = np.nonzero((win >= start) & (win < start + k))[0]
            if sel.size:
                grad[sel] = net.backward_rows(cache, sel * k + (win[sel] - start))
            start += k
        return vals[rows, win], grad

    def trace_segments(
        self,
        a: np.ndarray,
        direction: np.ndarray,
        goal_t: np.ndarray,
        active: np.ndarray,
        margin: float,
        eps: float,
        max_steps: int,
        start_value: np.ndarray | None = None,
    ) -> tuple[np.ndarray, int] | None:
        """Compiled sphere tracing, the optional fast path of
        :func:`nscdf.plan.tracing.segments_free` (which prepares the arguments): step for
        step the same algorithm and the same float32 field values, in one call.

        Args:
            a: (S, D) segment starts; direction: (S, D) unit directions.
            goal_t: (S,) distance along each segment at which it is proven free.
            active: indices of the segments to trace (the others stay not free).
            margin, eps, max_steps, start_value: as in ``segments_free``.

        Returns:
            ``(free (S,) bool, field evaluations)``, or None when the batch is large
            enough for the torch path (the caller then traces op by op).
        """
        if len(active) >= self.torch_threshold or self.small_batch != "numba":
            return None
        a = np.ascontiguousarray(a, dtype=np.float64)
        direction = np.ascontiguousarray(direction, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self.dim or direction.shape != a.shape:
            raise ValueError(f"a and direction must have shape (S, {self.dim}), got "
                             f"{a.shape} and {direction.shape}")
        if not (np.isfinite(a).all() and np.isfinite(direction).all()):
            raise ValueError("segment ends contain NaN or inf")
        use_r0 = start_value is not None
        r0 = (np.ascontiguousarray(start_value, dtype=np.float64) if use_r0
              else np.zeros(len(a)))
        if r0.shape != (len(a),):
            raise ValueError(f"start_value must have shape ({len(a)},), got {r0.shape}")
        free, n_evals = _nb_trace(
            a, direction, np.ascontiguousarray(goal_t, dtype=np.float64),
            np.ascontiguousarray(active, dtype=np.int64), float(margin), float(eps),
            int(max_steps), r0, use_r0, *self._kernel_nets, self._kernel_fold,
        )
        return free, int(n_evals)

    def query_kernel_args(self) -> tuple[tuple, int] | None:
        """The networks as flat arguments of the compiled kernels and the batch size from
        which this field leaves numba, for a planner composing them in one compiled query
        (:mod:`nscdf.plan._fused`); None when small batches do not run in numba."""
        if self.small_batch != "numba":
            return None
        return self._kernel_nets + (self._kernel_fold,), self.torch_threshold

    def connect_ends(
        self,
        ends: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        centres: np.ndarray,
        radii: np.ndarray,
        alive: np.ndarray,
        k: int,
        tol: float,
        eps: float,
        max_steps: int,
        checked: bool = False,
        trace: bool = True,
        centres_t: np.ndarray | None = None,
    ) -> tuple | None:
        """Compiled connect step of a PBRM query (the optional fast path of
        :meth:`nscdf.plan.PBRMPlanner.plan`): field values and effective radii of the two
        ends, the roadmap balls each end's ball intersects and, for an end that meets none,
        its ``k`` nearest candidates (live centres, whose segments are sphere traced; for a
        hybrid end the nearest ball surfaces), with the same values, batches and steps as
        the planner's op-by-op path, in one call.

        Args:
            ends: (2, D) start and goal (inside the limits, finite: validated by the caller).
            lower, upper: (D,) joint limits.
            centres, radii, alive: the roadmap's (m, D) centres, (m,) radii, (m,) live mask.
            k: nearest centres tried per end; tol: ball-overlap tolerance.
            eps, max_steps: sphere-tracing failure radius and step limit.
            checked: both ends are hybrid (linked by the caller's conventional checker).
            trace: trace the candidates' segments; False leaves ``free`` empty (the
                planner's lazy link search traces the few it needs).
            centres_t: ``centres`` transposed, (D, m) in C order, if the caller keeps it
                (the planner does: its roadmap is fixed); made here otherwise.

        Returns:
            ``(values, radii, dist, links, n_links, tried, n_tried, free, n_evals)`` as
            :func:`_nb_connect`, or None when this field does not run its small batches in
            numba (the caller then works op by op).
        """
        if self.small_batch != "numba" or 2 * k >= self.torch_threshold:
            return None
        ends = np.ascontiguousarray(ends, dtype=np.float64)
        if ends.shape != (2, self.dim):
            raise ValueError(f"ends must have shape (2, {self.dim}), got {ends.shape}")
        if centres_t is None:
            centres_t = np.ascontiguousarray(np.asarray(centres).T)
        return _nb_connect(
            ends, np.ascontiguousarray(lower, dtype=np.float64),
            np.ascontiguousarray(upper, dtype=np.float64), centres, centres_t, radii, alive, int(k),
            float(tol), bool(checked), bool(trace), self.margin, float(eps), int(max_steps),
            *self._kernel_nets, self._kernel_fold,
        )

    def trace_links(
        self, ends: np.ndarray, values: np.ndarray, which: np.ndarray, ids: np.ndarray,
        centres: np.ndarray, radii: np.ndarray, lower: np.ndarray, upper: np.ndarray,
        eps: float, max_steps: int,
    ) -> tuple[np.ndarray, int] | None:
        """Compiled tracing of PBRM query links (the lazy link search of
        :class:`nscdf.plan.PBRMPlanner`): segments ``ends[which] -> centres[ids]``, stopping
        at the target ball (``radii[ids]``), the first step from the ends' field
        ``values``; the links :meth:`connect_ends` traces, one call. None when this field
        does not run its small batches in numba.

        Returns:
            ``(free (S,) bool, field evaluations)``.
        """
        if self.small_batch != "numba" or len(ids) >= self.torch_threshold:
            return None
        return _nb_trace_links(
            np.ascontiguousarray(ends, dtype=np.float64),
            np.ascontiguousarray(values, dtype=np.float64),
            np.ascontiguousarray(which, dtype=np.int64), np.ascontiguousarray(ids, dtype=np.int64),
            centres, radii, np.ascontiguousarray(lower, dtype=np.float64),
            np.ascontiguousarray(upper, dtype=np.float64), self.margin, float(eps),
            int(max_steps), *self._kernel_nets, self._kernel_fold,
        )

    def lazy_links(
        self, ends: np.ndarray, values: np.ndarray, table: np.ndarray, cand: np.ndarray,
        n_cand: np.ndarray, deferred: np.ndarray, weights: np.ndarray, bound: float,
        centres: np.ndarray, radii: np.ndarray, lower: np.ndarray, upper: np.ndarray,
        eps: float, max_steps: int,
    ) -> tuple[np.ndarray, int] | None:
        """Compiled lazy link search of a PBRM query (:func:`_nb_lazy_links`; the
        algorithm is :meth:`nscdf.plan.PBRMPlanner._lazy_links`), tracing with
        :meth:`trace_links`; None when this field does not run small batches in numba."""
        if self.small_batch != "numba" or 2 * cand.shape[1] >= self.torch_threshold:
            return None
        return _nb_lazy_links(
            np.ascontiguousarray(ends, dtype=np.float64),
            np.ascontiguousarray(values, dtype=np.float64), table, cand, n_cand, deferred,
            weights, float(bound), centres, radii, np.ascontiguousarray(lower, dtype=np.float64),
            np.ascontiguousarray(upper, dtype=np.float64), self.margin, float(eps),
            int(max_steps), *self._kernel_nets, self._kernel_fold,
        )

    def trace_chains(
        self,
        a: np.ndarray,
        u: np.ndarray,
        goal_t: np.ndarray,
        start_radius: np.ndarray | None,
        margin: float,
        step_fraction: float,
        eps: float,
        max_balls: int,
    ) -> list[tuple[np.ndarray, np.ndarray] | None] | None:
        """Compiled ball chains, the optional fast path of
        :func:`nscdf.plan.tracing.trace_chains` (which prepares the arguments and documents
        the result); None when the batch is large enough for the torch path."""
        if len(a) >= self.torch_threshold or self.small_batch != "numba":
            return None
        a = np.ascontiguousarray(a, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self.dim or u.shape != a.shape:
            raise ValueError(f"a and u must have shape (S, {self.dim}), got {a.shape} and {u.shape}")
        if not (np.isfinite(a).all() and np.isfinite(u).all()):
            raise ValueError("segment ends contain NaN or inf")
        cap = (np.full(len(a), np.inf) if start_radius is None
               else np.asarray(start_radius, dtype=np.float64).reshape(-1))
        ok, tb, rb, nb = _nb_chains(
            a, u, np.ascontiguousarray(goal_t, dtype=np.float64), cap, float(margin),
            float(step_fraction), float(eps), int(max_balls), *self._kernel_nets, self._kernel_fold,
        )
        out: list[tuple[np.ndarray, np.ndarray] | None] = []
        for i in range(len(a)):
            if not ok[i]:
                out.append(None)
                continue
            k = int(nb[i])
            out.append((a[i] + tb[i, :k, None] * u[i], rb[i, :k].copy()))
        return out

    def fold(self) -> list[dict]:
        """Fold every network whose gain is at least ``fold_min_gain`` over ``fold_cells``
        cells of :attr:`box` (:func:`nscdf.learn.folded.fold_component`); later large-batch
        value calls use the folded cells. The gain (dense / folded multiply-adds per row) is
        first estimated on 48 cells, so a network that would not pay is not built. Returns
        one summary per network: width, components, folded, cells, gain and megabytes
        (estimated if not folded), build seconds. Networks are folded in order (obstacles,
        then self) while the total stays within ``fold_max_mb``."""
        if self.box is None:
            raise ValueError("fold needs the field's box (pass box=(lower, upper))")
        lo, hi = self.box
        t_fold = time.perf_counter()
        self.folded, summary, self._fold_groups = [], [], []
        total_mb = 0.0
        for n in self._nets:
            t0 = time.perf_counter()
            comp = lambda k, probe=0, n=n: fold_component(
                n.a_q[min(k, len(n.a_q) - 1)], n.c[k], n.w2, n.b2, n.w3, n.b3, n.w4, n.b4, lo,
                hi, self.fold_cells, probe)
            K = n.c.shape[0]
            # estimated on 48 cells: skip builds that would not pay or not fit in memory
            gain, mb = comp(0, probe=48)
            mb *= K
            keep = gain >= self.fold_min_gain and total_mb + mb <= self.fold_max_mb
            fcs = [comp(k) for k in range(K)] if keep else None
            if keep:
                gain = min(fc.dense_macs / max(fc.macs, 1.0) for fc in fcs)
                mb = sum(fc.nbytes for fc in fcs) / 1e6
                total_mb += mb
            self.folded.append(fcs)
            summary.append({
                "width": int(n.c.shape[1]), "components": K, "folded": bool(keep),
                "cells": fcs[0].n_cells if keep else None, "gain": float(gain),
                "megabytes": float(mb), "estimated": not keep,
                "build_s": time.perf_counter() - t0,
            })
        self._fold_groups = group_components([fc for f in self.folded if f for fc in f])
        if self.small_batch_folded:  # keep the small-batch kernels on the new cells
            self._kernel_fold = self._pack_fold()
        self.fold_seconds += time.perf_counter() - t_fold
        return summary

    @property
    def small_batch_folded(self) -> bool:
        """Small batches run through the folded cells (:meth:`fold_small_batches`)."""
        return self._kernel_fold.args[0] > 0

    def _pack_fold(self) -> tuple:
        pair = (list(range(len(self._nets))) * 2)[:2]  # the kernels' network pair
        return pack_groups(self._fold_groups, tuple(self.folded[i] is None for i in pair))

    def fold_small_batches(self) -> float:
        """Evaluate small batches (a planner's queries: its ends, traced rays and chains)
        through the folded cells too: folds the networks first if they are not
        (:meth:`fold`, about 1 s per network and obstacle), then every value call below
        ``torch_threshold`` rows and the compiled query kernels read each row's cell of the
        folded networks (:func:`nscdf.learn.folded.fold_rows_min`) instead of the dense
        hidden layers; networks that did not fold, and rows outside the box, stay dense.
        Values equal the dense ones up to float32 rounding of the folded weights. Gradients
        (:meth:`value_and_grad`, ball growth) stay dense. A no-op without a ``box``, for
        float64 fields (the cells are float32) and with ``small_batch="numpy"``.

        Returns:
            the seconds this call spent folding (0 when the networks were folded already).
        """
        if self.box is None or self.dtype != np.float32 or self.small_batch != "numba":
            return 0.0
        t0 = time.perf_counter()
        if self.folded is None:
            self.fold()
        t1 = time.perf_counter()
        self._kernel_fold = self._pack_fold()
        t2 = time.perf_counter()
        self.fold_seconds += t2 - t1
        return t2 - t0

    def _bulk_min(self, q: np.ndarray, grad: bool = False):
        """Field values (B,) of a large batch (and, with ``grad``, the gradients (B, D) of
        the minimising components): folded networks through their cells (rows outside the
        box densely), the others through torch."""
        if self.folded is None and self.box is not None and self.fold_mode == "auto":
            self._bulk_rows += len(q)
            if self._bulk_rows >= self.fold_after_rows:
                self.fold()
        if not self._fold_groups:
            if grad:
                return self._dense_value_and_grad(q)
            return self._components(q, grad=False)[0].min(axis=1)
        B = len(q)
        dense = [i for i, f in enumerate(self.folded) if f is None]
        g = np.zeros((B, self.dim), dtype=np.float32) if grad else None
        if dense and grad:
            v, gd = self._dense_value_and_grad(q, nets=dense)
            out, g[:] = np.ascontiguousarray(v, dtype=np.float32), gd
        elif dense:
            out = np.ascontiguousarray(self._torch_components(q, False, nets=dense)[0].min(axis=1),
                                       dtype=np.float32)
        else:
            out = np.full(B, np.inf, dtype=np.float32)
        threads = self.torch_threads or min(os.cpu_count() or 1, 8)
        outside = [folded_min(grp, q, out, threads, g) for grp in self._fold_groups]
        rows = np.unique(np.concatenate(outside))
        if len(rows):  # rows outside the box (in some group's coordinates): folded networks densely
            for i, f in enumerate(self.folded):
                if f is None:
                    continue
                v, gr = self._nets[i].forward(q[rows], grad)
                k = v.argmin(axis=1)
                v = v[np.arange(len(rows)), k]
                better = v < out[rows]
                out[rows[better]] = v[better]
                if grad:
                    g[rows[better]] = gr[np.flatnonzero(better), k[better]]
        out = out.astype(self.dtype, copy=False)
        return (out, g.astype(self.dtype, copy=False)) if grad else out

    def components(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Value and gradient of every component.

        Args:
            q: (B, D) configurations (planned coordinates).

        Returns:
            ``(values (B, M), gradients (B, M, D))``; obstacles first, self last.
        """
        q = self._check(q)
        return self._components(q, grad=True)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        """(B, D) -> (B,) combined signed distance (min over components)."""
        q = self._check(q)
        if q.shape[0] < self.torch_threshold and self.small_batch == "numba":
            return _nb_min(q, *self._kernel_nets, self._kernel_fold).astype(self.dtype)  # one call, min inside
        if q.shape[0] == 1:
            return np.array([min(net.forward_single(q[0])[0].min() for net in self._nets)])
        if q.shape[0] >= self.torch_threshold:
            return self._bulk_min(q)
        vals, _ = self._components(q, grad=False)
        return vals.min(axis=1)

    def value_and_grad(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Combined value and the gradient of the minimising component.

        Args:
            q: (B, D) configurations.

        Returns:
            ``(values (B,), gradients (B, D))``.
        """
        q = self._check(q)
        if q.shape[0] < self.torch_threshold and self.small_batch == "numba":
            return self._value_and_grad_numba(q)
        if q.shape[0] == 1:
            return self._value_and_grad_single(q[0])
        if q.shape[0] < self.torch_threshold:
            return self._value_and_grad_numpy(q)
        return self._bulk_min(q, grad=True)

    def _dense_value_and_grad(self, q: np.ndarray, nets: list[int] | None = None):
        """Value and gradient of the minimising component of the networks ``nets`` (all by
        default) through torch."""
        vals, grads = self._torch_components(q, True, nets=nets)
        if vals.shape[1] == 1:
            return vals[:, 0], grads[:, 0]
        i = vals.argmin(axis=1)
        rows = np.arange(q.shape[0])
        return vals[rows, i], grads[rows, i]


SignedDistanceField = NeuralSCDF
"""Alias used by the design document."""
