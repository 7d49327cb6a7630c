"""The temporal shortest path through point candidates (paper Sec. 3.1, Eq. 1, Fig. 2).

Per joint, the candidates of each frame are the vertices of one layer of a
directed acyclic graph; every vertex is joined to every vertex of the next
frame with weight ``||v_i - v_j||`` (Eq. 1), and a vertex may carry a cost of
its own (for example its reprojection error). The path of least total cost
through all layers is found by dynamic programming (Viterbi): one sweep forward
over frames keeping the best cost to reach each vertex and its predecessor, one
sweep back. The sweeps are loops over time, inherent to the recursion; each
step is vectorised over joints and candidates (an (n_joints, S, S) array).

A frame where a joint has no valid candidate ends that joint's path; the next
frame with candidates starts a new, independent segment.

:func:`shortest_path` takes every frame's candidates at once; :class:`PathStream`
takes them a block at a time and keeps only one small predecessor index per
candidate (1 byte for up to 255 candidates), with the same result, so that a
long trial's candidates never have to be held together.
"""
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from sportspose.pipeline.threads import thread_budget
from sportspose.protocols.errors import InputError

_CHUNK = 64  # frames prepared together before their sequential steps
_MAX_THREADS = 4


def _augment(points, valid, order, last_pts, last_ok, aug_prev, aug_now):
    """Fill the augmented float32 rows of a chunk of frames (see :func:`shortest_path`)."""
    ok = np.take_along_axis(valid, order, axis=2)
    pts = np.take_along_axis(points, order[..., None], axis=2)              # (f, J, k, 3)
    centre = np.where(ok[..., None], pts, 0.0).sum(axis=2) / np.maximum(ok.sum(axis=2), 1)[..., None]
    now = np.where(ok[..., None], pts - centre[:, :, None], 0.0)
    if last_pts is None:
        last_pts, last_ok = np.zeros_like(pts[0]), np.zeros_like(ok[0])
    prev_pts = np.concatenate([last_pts[None], pts[:-1]])
    prev_ok = np.concatenate([last_ok[None], ok[:-1]])
    prev = np.where(prev_ok[..., None], prev_pts - centre[:, :, None], 0.0)
    aug_prev[..., :3] = prev
    aug_prev[..., 3] = np.einsum("...k,...k->...", prev, prev)
    aug_prev[..., 4] = 1.0
    aug_now[:, :, :3, :] = -2.0 * np.swapaxes(now, 2, 3)
    aug_now[:, :, 3, :] = 1.0
    aug_now[:, :, 4, :] = np.einsum("...k,...k->...", now, now)


def _workers(n_items):
    return max(1, min(n_items, thread_budget(), _MAX_THREADS))


def shortest_path(points, valid, *, node_cost=None):
    """Choose one candidate per frame and joint: the least-cost path of each segment.

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_joints, n_candidates, 3)
        Candidate positions, mm.
    valid : ndarray of bool, shape (n_frames, n_joints, n_candidates)
        Vertices that exist; invalid ones are never chosen (their points may be NaN).
    node_cost : ndarray, shape (n_frames, n_joints, n_candidates), optional
        Cost of visiting each vertex, in the units of the edge weights (mm).
        None: edges only (the paper's Eq. 1).

    Returns
    -------
    choice : ndarray of int, shape (n_frames, n_joints)
        Index of the chosen candidate; -1 where a frame has no valid candidate.
    """
    points = np.asarray(points, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    if points.ndim != 4 or points.shape[-1] != 3 or valid.shape != points.shape[:-1]:
        raise InputError(f"points has shape {points.shape} and valid {valid.shape} but expected "
                         "(n_frames, n_joints, n_candidates, 3) and (n_frames, n_joints, n_candidates)")
    n_frames, n_joints, n_cand, _ = points.shape
    if node_cost is not None:
        node_cost = np.asarray(node_cost, dtype=float)
        if node_cost.shape != valid.shape:
            raise InputError(f"node_cost has shape {node_cost.shape} but expected {valid.shape}")
    choice = np.full((n_frames, n_joints), -1, dtype=np.int64)
    if n_frames == 0 or n_cand == 0:
        return choice
    # Joints are independent: split them over threads (numpy releases the GIL
    # in the array operations that dominate each step).
    groups = np.array_split(np.arange(n_joints), _workers(n_joints if n_frames * n_cand > 10_000 else 1))
    if len(groups) > 1:
        with ThreadPoolExecutor(len(groups)) as pool:
            parts = list(pool.map(lambda g: _shortest_path(points[:, g], valid[:, g],
                                                           None if node_cost is None else node_cost[:, g]), groups))
        for g, part in zip(groups, parts):
            choice[:, g] = part
        return choice
    return _shortest_path(points, valid, node_cost)


def _shortest_path(points, valid, node_cost):
    n_frames, n_joints, n_cand, _ = points.shape
    choice = np.full((n_frames, n_joints), -1, dtype=np.int64)

    # Compact to the valid candidates (the same slot count for every frame and
    # joint: the most any has), so that a step costs what exists, not S^2.
    n_valid = valid.sum(axis=2)                              # (F, J)
    any_valid = n_valid > 0
    width = max(int(n_valid.max()), 1)
    order = np.argsort(~valid, axis=2, kind="stable")[:, :, :width]   # valid first, in index order
    if node_cost is None:
        node = np.zeros((n_frames, n_joints, width), dtype=np.float32)
    else:
        node = np.take_along_axis(node_cost, order, axis=2).astype(np.float32)
    node[~np.take_along_axis(valid, order, axis=2)] = np.inf

    # Distances by one small product per step: [a, |a|^2, 1] . [-2b, 1, |b|^2]
    # = |a - b|^2 (a: slot of frame t-1, b: slot of frame t), in float32 on
    # coordinates centred on frame t's candidates (so no digits are lost).
    aug_prev = np.empty((n_frames, n_joints, width, 5), dtype=np.float32)
    aug_now = np.empty((n_frames, n_joints, 5, width), dtype=np.float32)
    acc = np.empty((n_frames, n_joints, width), dtype=np.float32)
    d = np.empty((n_joints, width, width), dtype=np.float32)    # (J, k_prev, k_now)
    last_pts = last_ok = None
    for c0 in range(0, n_frames, _CHUNK):
        c1 = min(c0 + _CHUNK, n_frames)
        _augment(points[c0:c1], valid[c0:c1], order[c0:c1], last_pts, last_ok,
                 aug_prev[c0:c1], aug_now[c0:c1])
        last_pts = np.take_along_axis(points[c1 - 1], order[c1 - 1][..., None], axis=1)
        last_ok = np.take_along_axis(valid[c1 - 1], order[c1 - 1], axis=1)
        for t in range(c0, c1):
            if t == 0:
                acc[0] = node[0]
                continue
            np.matmul(aug_prev[t], aug_now[t], out=d)
            np.abs(d, out=d)            # rounding can make a zero distance slightly negative
            np.sqrt(d, out=d)
            d += acc[t - 1][:, :, None]
            reach = np.minimum.reduce(d, axis=1)
            # Costs are kept relative to the layer's best: only differences matter.
            cont = any_valid[t - 1]
            reach -= np.where(cont, reach.min(axis=1), 0.0)[:, None]
            acc[t] = np.where(cont[:, None], node[t] + reach, node[t])

    # Back: a segment ends where the next frame has no candidate; the
    # predecessor of the chosen slot is recomputed there (a (J, k) step).
    joints = np.arange(n_joints)
    cur = np.zeros(n_joints, dtype=np.int64)
    slot = np.full((n_frames, n_joints), -1, dtype=np.int64)
    for t in range(n_frames - 1, -1, -1):
        here = any_valid[t]
        if t + 1 < n_frames:
            nxt = aug_now[t + 1][joints, :, cur]                               # (J, 5)
            d_back = np.abs(aug_prev[t + 1] @ nxt[..., None])[..., 0]          # (J, k)
            follow = (np.sqrt(d_back) + acc[t]).argmin(axis=1)
            end = here & ~any_valid[t + 1]
        else:
            follow = cur
            end = here
        cur = np.where(end, acc[t].argmin(axis=1), follow)
        slot[t] = np.where(here, cur, -1)
        cur = np.where(here, cur, 0)
    has = slot >= 0
    choice[has] = np.take_along_axis(order, np.where(has, slot, 0)[..., None], axis=2)[..., 0][has]
    return choice


def path_cost(points, choice, *, node_cost=None):
    """Total cost of given choices per joint (Eq. 1 edges within segments plus node costs).

    Parameters
    ----------
    points : ndarray, shape (n_frames, n_joints, n_candidates, 3)
    choice : ndarray of int, shape (n_frames, n_joints)
        -1 where nothing is chosen (a segment break).
    node_cost : ndarray, shape (n_frames, n_joints, n_candidates), optional

    Returns
    -------
    ndarray, shape (n_joints,)
    """
    points = np.asarray(points, dtype=float)
    choice = np.asarray(choice)
    has = choice >= 0
    idx = np.where(has, choice, 0)
    chosen = np.take_along_axis(points, idx[..., None, None], axis=2)[:, :, 0]
    step = np.linalg.norm(np.diff(chosen, axis=0), axis=-1)
    both = has[1:] & has[:-1]
    total = np.where(both, step, 0.0).sum(axis=0)
    if node_cost is not None:
        nc = np.take_along_axis(np.asarray(node_cost, dtype=float), idx[..., None], axis=2)[..., 0]
        total = total + np.where(has, nc, 0.0).sum(axis=0)
    return total


class PathStream:
    """:func:`shortest_path` fed a block of frames at a time, in memory that does not
    hold the candidates of the whole trial.

    The forward sweep needs only the previous frame's candidates and costs, so
    each block advances it and is then dropped; what is kept per frame is the
    best predecessor of each candidate (a small integer), the best candidate
    where a segment ends, and which joints have any candidate. :meth:`finish`
    walks back over those. The arithmetic is that of :func:`shortest_path`
    (the same float32 steps, joint groups and compaction), so the choices are
    the same.

    Parameters
    ----------
    n_frames, n_joints, n_candidates : int
        Shape of the whole trial's candidates (n_frames, n_joints, n_candidates, 3).
    """

    def __init__(self, n_frames, n_joints, n_candidates):
        self.shape = (int(n_frames), int(n_joints), int(n_candidates))
        dtype = np.uint8 if n_candidates <= 255 else np.int16 if n_candidates <= 32767 else np.int32
        self._pred = np.zeros(self.shape, dtype=dtype)              # best predecessor of each candidate
        self._end = np.zeros(self.shape[:2], dtype=dtype)           # best candidate where a segment ends
        self._any = np.zeros(self.shape[:2], dtype=bool)
        self._t = 0
        # The joint groups of shortest_path: its compaction width is per group.
        n_workers = _workers(n_joints if n_frames * n_candidates > 10_000 else 1)
        # (contiguous, so that slices of the stored arrays are views the threads fill)
        self._groups = [_GroupState(slice(int(g[0]), int(g[-1]) + 1))
                        for g in np.array_split(np.arange(n_joints), n_workers) if g.size]
        self._pool = ThreadPoolExecutor(len(self._groups)) if len(self._groups) > 1 else None

    def advance(self, points, valid, *, node_cost=None):
        """Take the next frames.

        Parameters
        ----------
        points : ndarray, shape (n, n_joints, n_candidates, 3)
        valid : ndarray of bool, shape (n, n_joints, n_candidates)
        node_cost : ndarray, shape (n, n_joints, n_candidates), optional
            As :func:`shortest_path`; None in every block or in none.
        """
        points = np.asarray(points, dtype=float)
        valid = np.asarray(valid, dtype=bool)
        n = points.shape[0]
        if points.shape[1:] != self.shape[1:] + (3,) or valid.shape != points.shape[:-1] \
                or self._t + n > self.shape[0]:
            raise InputError(f"points has shape {points.shape} and valid {valid.shape} but expected "
                             f"(n, {self.shape[1]}, {self.shape[2]}, 3) and (n, {self.shape[1]}, {self.shape[2]}) "
                             f"with at most {self.shape[0] - self._t} frames left")
        if node_cost is not None:
            node_cost = np.asarray(node_cost, dtype=float)
            if node_cost.shape != valid.shape:
                raise InputError(f"node_cost has shape {node_cost.shape} but expected {valid.shape}")
        if n == 0 or self.shape[2] == 0:
            self._t += n
            return
        t0 = self._t

        def run(group):
            g = group.joints
            group.advance(points[:, g], valid[:, g], None if node_cost is None else node_cost[:, g],
                          t0, self._pred[:, g], self._end[:, g], self._any[:, g])
        if self._pool is not None:
            list(self._pool.map(run, self._groups))
        else:
            run(self._groups[0])
        self._t += n

    def finish(self):
        """The choices, once every frame was given.

        Returns
        -------
        choice : ndarray of int, shape (n_frames, n_joints)
            As :func:`shortest_path`.
        """
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        n_frames, n_joints, n_cand = self.shape
        if self._t != n_frames:
            raise InputError(f"{self._t} frames were given but the path was set up for {n_frames}")
        choice = np.full((n_frames, n_joints), -1, dtype=np.int64)
        if n_frames == 0 or n_cand == 0:
            return choice
        joints = np.arange(n_joints)
        cur = np.zeros(n_joints, dtype=np.int64)
        for t in range(n_frames - 1, -1, -1):
            here = self._any[t]
            if t + 1 < n_frames:
                end = here & ~self._any[t + 1]
                follow = self._pred[t + 1, joints, cur]
            else:
                end, follow = here, cur
            cur = np.where(end, self._end[t], follow).astype(np.int64)
            choice[t] = np.where(here, cur, -1)
            cur = np.where(here, cur, 0)
        return choice


class _GroupState:
    """Forward-sweep state of one group of joints between blocks (compacted slots)."""

    def __init__(self, joints):
        self.joints = joints
        self.width = 1
        self.last_pts = self.last_ok = self.last_order = self.last_acc = self.last_any = None

    def _carry(self, width):
        """The previous frame's slots padded to ``width`` (padding: invalid)."""
        pad = width - self.last_ok.shape[1]
        if pad == 0:
            return self.last_pts, self.last_ok, self.last_order, self.last_acc
        return (np.pad(self.last_pts, ((0, 0), (0, pad), (0, 0))), np.pad(self.last_ok, ((0, 0), (0, pad))),
                np.pad(self.last_order, ((0, 0), (0, pad))),
                np.pad(self.last_acc, ((0, 0), (0, pad)), constant_values=np.inf))

    def advance(self, points, valid, node_cost, t0, pred, end, any_out):
        n, n_joints = points.shape[:2]
        n_valid = valid.sum(axis=2)
        any_valid = n_valid > 0
        any_out[t0:t0 + n] = any_valid
        # shortest_path compacts to the most valid candidates of the whole trial;
        # the running most (never less than the previous block's) gives the
        # same slots wherever that is reached.
        self.width = width = max(self.width, int(n_valid.max()))
        order = np.argsort(~valid, axis=2, kind="stable")[:, :, :width]
        ok = np.take_along_axis(valid, order, axis=2)
        if node_cost is None:
            node = np.zeros((n, n_joints, width), dtype=np.float32)
        else:
            node = np.take_along_axis(node_cost, order, axis=2).astype(np.float32)
        node[~ok] = np.inf
        # The products of shortest_path transposed, (k_now, k_prev): the same
        # terms in the same order, with the minimum over predecessors along
        # the contiguous axis.
        rows_now = np.empty((n, n_joints, width, 5), dtype=np.float32)
        cols_prev = np.empty((n, n_joints, 5, width), dtype=np.float32)
        if self.last_ok is None:
            last_pts = last_ok = last_order = acc = None
        else:
            last_pts, last_ok, last_order, acc = self._carry(width)
        for c0 in range(0, n, _CHUNK):
            c1 = min(c0 + _CHUNK, n)
            _augment(points[c0:c1], valid[c0:c1], order[c0:c1], last_pts, last_ok,
                     np.swapaxes(cols_prev[c0:c1], 2, 3), np.swapaxes(rows_now[c0:c1], 2, 3))
            last_pts = np.take_along_axis(points[c1 - 1], order[c1 - 1][..., None], axis=1)
            last_ok = ok[c1 - 1]
        d = np.empty((n_joints, width, width), dtype=np.float32)    # (J, k_now, k_prev)
        best = np.zeros((n, n_joints, width), dtype=np.intp)      # best slot of frame t-1 per slot of t
        accs = np.empty((n, n_joints, width), dtype=np.float32)
        rows = np.arange(n_joints * width)
        for k in range(n):
            t = t0 + k
            if t == 0:
                accs[0] = acc = node[0]
                continue
            np.matmul(rows_now[k], cols_prev[k], out=d)
            np.abs(d, out=d)            # as shortest_path, step for step
            np.sqrt(d, out=d)
            d += acc[:, None, :]
            b = d.argmin(axis=2)
            best[k] = b
            reach = d.reshape(-1, width)[rows, b.ravel()].reshape(n_joints, width)
            cont = any_valid[k - 1] if k else self.last_any
            reach -= np.where(cont, reach.min(axis=1), 0.0)[:, None]
            accs[k] = acc = np.where(cont[:, None], node[k] + reach, node[k])
        # Slots to candidate indices, for the whole block at once.
        prev_order = np.concatenate([(order[:1] if last_order is None else last_order[None]), order[:-1]])
        np.put_along_axis(pred[t0:t0 + n], order, np.take_along_axis(prev_order, best, axis=2), axis=2)
        # The best candidate of each frame: used where the frame ends a segment.
        end[t0:t0 + n] = np.take_along_axis(order, accs.argmin(axis=2)[..., None], axis=2)[..., 0]
        self.last_order, self.last_acc, self.last_any = order[-1], acc, any_valid[-1]
        self.last_pts, self.last_ok = last_pts, last_ok
