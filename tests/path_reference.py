"""An independent reference of the temporal shortest path: a plain float64 Viterbi, one joint at a time.

Written from the definition (paper Eq. 1 plus node costs, a frame without a
valid candidate ending a segment), with none of PathStream's float32 rows,
compaction, blocks or survivor bookkeeping, so that the two can be compared on
the same candidates.
"""
import numpy as np


def reference_path(points, valid, node_cost=None):
    """Least-cost choice per joint and its total cost.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_joints, n_candidates, 3)
    valid : ndarray of bool, shape (n_frames, n_joints, n_candidates)
    node_cost : ndarray, shape (n_frames, n_joints, n_candidates), optional

    Returns
    -------
    choice : ndarray of int, shape (n_frames, n_joints)
        -1 where a frame has no valid candidate.
    cost : ndarray, shape (n_joints,)
        Total cost of the choice, summed over segments.
    """
    n_frames, n_joints = valid.shape[:2]
    node = np.zeros(valid.shape) if node_cost is None else np.asarray(node_cost, dtype=float)
    choice = np.full((n_frames, n_joints), -1, dtype=np.int64)
    cost = np.zeros(n_joints)
    for j in range(n_joints):
        layers = []                                     # per frame: (indices, acc, predecessor positions)
        for t in range(n_frames):
            idx = np.flatnonzero(valid[t, j])
            if idx.size == 0:
                layers.append(None)
                continue
            here = node[t, j, idx]
            prev = layers[-1] if layers else None
            if prev is None:
                layers.append((idx, here, None))
                continue
            d = np.linalg.norm(points[t - 1, j, prev[0]][:, None] - points[t, j, idx][None], axis=-1)
            total = prev[1][:, None] + d
            layers.append((idx, here + total.min(axis=0), total.argmin(axis=0)))
        pos = None
        for t in range(n_frames - 1, -1, -1):
            layer = layers[t]
            if layer is None:
                pos = None
                continue
            if pos is None:                              # a segment ends here
                pos = int(layer[1].argmin())
                cost[j] += layer[1][pos]
            choice[t, j] = layer[0][pos]
            pos = None if layer[2] is None else int(layer[2][pos])
    return choice, cost
