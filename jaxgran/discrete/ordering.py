"""Fill-reducing orderings of the particles for sparse direct solves.

The stiffness matrix of a packing has the sparsity of its contact graph (one ``k x k`` block
a particle and a contact, ``k = d + r``). The particles have positions, so a geometric
nested dissection orders them well at the particle (block) level, which is both cheaper to
compute than a minimum-degree ordering of the scalar matrix and gives less fill: for a 2D
packing of 1e5 disks (coordination 6) SuperLU's ``MMD_AT_PLUS_A`` on the scalar matrix
fills 33 % more (nnz(L+U) 1.00e8 against 7.50e7) and takes 3.5 times longer to factor
(15.1 s against 4.3 s); ``COLAMD`` 2.3 times the fill and 6.7 times the time
(``benchmarks/results/discrete_scaling_z6_orderings.json``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["nested_dissection", "post_order_index"]


def post_order_index(level: np.ndarray, label: np.ndarray, depth: int) -> np.ndarray:
    """Post-order position of the nodes ``(level, label)`` of a complete binary tree whose
    leaves are at ``depth`` (label: index within the level, left to right).

    A node's subtree at level ``t`` has ``s(t) = 2^(depth - t + 1) - 1`` nodes; every time
    the path from the root turns right at level ``t`` the whole left subtree there comes
    first, so ``post = sum_t bit_t s(t) + s(level) - 1``."""
    level = np.asarray(level, dtype=np.int64)
    label = np.asarray(label, dtype=np.int64)
    post = (np.int64(1) << (depth - level + 1)) - 2
    for t in range(1, int(level.max(initial=0)) + 1):
        below = level >= t
        bit = (label >> np.maximum(level - t, 0)) & 1
        post = post + np.where(below, bit * ((np.int64(1) << (depth - t + 1)) - 1), 0)
    return post


def nested_dissection(
    positions: np.ndarray, contacts: np.ndarray, leaf_size: int = 8, *, return_tree: bool = False
):
    """A geometric nested-dissection order of the particles, (N,) int (a permutation).

    Each domain (all particles at first) is split at the median of its longer bounding-box
    axis; the particles of one side that touch the other side form the separator (the side
    with fewer such particles is taken) and are numbered after both halves, recursively.
    All domains of a level are split at once (vectorized; a loop over the ``log2(N /
    leaf_size)`` levels only). The order is the post-order of the dissection tree.

    positions: (N, d); contacts: (M, 2) int. With ``return_tree``, returns
    ``(order, node, depth)``: ``node`` (N,) is the dissection-tree node of each particle in
    heap numbering (root 0, children of ``h`` are ``2h + 1`` and ``2h + 2``; separators of
    level ``l`` and leaves at level ``depth``). Contacts join a node only to itself, its
    ancestors or its descendants, which is what a multifrontal factorization needs.
    """
    X = np.asarray(positions, dtype=np.float64)
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    N, d = X.shape
    depth = max(0, int(np.ceil(np.log2(max(N / max(leaf_size, 1), 1.0)))))
    label = np.zeros(N, dtype=np.int64)  # index of a particle's node within its level
    sep_depth = np.full(N, -1, dtype=np.int64)  # level at which it became a separator
    a, b = con[:, 0], con[:, 1]
    for lev in range(depth):
        nlab = 1 << lev
        idx = np.nonzero(sep_depth < 0)[0]
        if len(idx) == 0:
            break
        lab = label[idx]
        lo = np.full((nlab, d), np.inf)
        hi = np.full((nlab, d), -np.inf)
        np.minimum.at(lo, lab, X[idx])
        np.maximum.at(hi, lab, X[idx])
        ext = np.where(np.isfinite(hi - lo), hi - lo, 0.0)
        axis = np.argmax(ext, axis=1)[lab]
        order = np.lexsort((X[idx, axis], lab))
        slab = lab[order]
        cnt = np.bincount(slab, minlength=nlab)
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        rank = np.arange(len(order)) - start[slab]
        side = np.full(N, -1, dtype=np.int64)
        side[idx[order]] = (rank >= cnt[slab] // 2).astype(np.int64)
        cross = (side[a] >= 0) & (side[b] >= 0) & (side[a] != side[b]) & (label[a] == label[b])
        ca, cb = a[cross], b[cross]
        left = np.unique(np.where(side[ca] == 0, ca, cb))
        right = np.unique(np.where(side[ca] == 0, cb, ca))
        nl = np.bincount(label[left], minlength=nlab)
        nr = np.bincount(label[right], minlength=nlab)
        use_left = nl <= nr
        sep = np.concatenate([left[use_left[label[left]]], right[~use_left[label[right]]]])
        sep_depth[sep] = lev
        act = sep_depth < 0
        label[act] = 2 * label[act] + side[act]
    sep_depth[sep_depth < 0] = depth
    order = np.argsort(post_order_index(sep_depth, label, depth), kind="stable")
    if return_tree:
        return order, (np.int64(1) << sep_depth) - 1 + label, depth
    return order
