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

With a ``beam`` of K, each frame's layer holds only its K candidates of least
node cost (a beam search): the sweep's work per frame falls from S^2 to K^2
distances. The path is then the shortest through those; a candidate outside
the beam is never chosen. On the synthetic lab (7 cameras, 120 candidates) a
beam of 32 changes the mean 3D error by at most 0.028 mm (:mod:`.params`).

:class:`PathStream` takes the candidates a block of frames at a time, so that a
long trial's candidates are never held together. What it keeps of a frame is
the best predecessor of each candidate (1 byte for up to 255 candidates), and
only until the frame is decided: the paths that reach the candidates of the
latest frame (the survivors) merge a few frames back, as in a streaming Viterbi
decoder, and every frame before the point where they all meet lies on the
shortest path whatever comes later. Those frames are decided at once and
their predecessors dropped, so the memory held does not grow with the trial
(only with how far back the survivors meet: where they do not, nothing is
dropped, and the result is the same).
"""
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sportspose.protocols.errors import InputError

_CHUNK = 64          # frames whose distance rows are prepared together
_LOOKBACK = 512      # frames searched back for the survivors' meeting point after each block


def _index_dtype(n: int) -> type[np.integer[Any]]:
    return np.uint8 if n <= 255 else np.int16 if n <= 32767 else np.int32


def path_cost(points: ArrayLike, choice: ArrayLike, *, node_cost: ArrayLike | None = None) -> NDArray[np.float64]:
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
    """The shortest path of each joint, fed a block of frames at a time (module docstring).

    Parameters
    ----------
    n_frames, n_joints, n_candidates : int
        Shape of the whole trial's candidates (n_frames, n_joints, n_candidates, 3).
    beam : int, optional
        Keep only the ``beam`` candidates of least node cost per frame and joint (module
        docstring); None or 0: every candidate (the exact shortest path). Applies to blocks
        given a node cost.
    """

    def __init__(self, n_frames: int, n_joints: int, n_candidates: int, *, beam: int | None = None) -> None:
        if beam is not None and (not isinstance(beam, (int, np.integer)) or beam < 0):
            raise InputError(f"beam is {beam!r} but must be a non-negative integer (0: every candidate)")
        self.beam = int(beam or 0)
        self.shape = (int(n_frames), int(n_joints), int(n_candidates))
        self._dtype = _index_dtype(n_candidates)
        self._choice = np.full(self.shape[:2], -1, dtype=np.int32 if n_candidates < 2**31 else np.int64)
        # Frames not yet decided: blocks of (first frame, predecessors (n, J, S), any valid (n, J),
        # best candidate (n, J)); ``_decided[j]``: frames before it are final for joint j.
        self._blocks: list[tuple[int, NDArray[Any], NDArray[np.bool_], NDArray[Any]]] = []
        self._decided = np.zeros(self.shape[1], dtype=np.int64)
        self._t = 0
        self.width = 1
        self._last: dict[str, Any] | None = None       # the previous frame: compacted points, validity, order, cost, any valid
        self._last_valid: NDArray[np.bool_] | None = None  # (J, S) the latest frame's vertices, in candidate order
        self.peak_frames = 0     # most frames held undecided (for the memory figures)

    # -- forward sweep -----------------------------------------------------
    def advance(self, points: ArrayLike, valid: ArrayLike, *, node_cost: ArrayLike | None = None) -> None:
        """Take the next frames.

        Parameters
        ----------
        points : ndarray, shape (n, n_joints, n_candidates, 3)
            Candidate positions, mm (NaN where invalid).
        valid : ndarray of bool, shape (n, n_joints, n_candidates)
            Vertices that exist; invalid ones are never chosen.
        node_cost : ndarray, shape (n, n_joints, n_candidates), optional
            Cost of visiting each vertex, in the units of the edge weights (mm);
            None in every block (edges only: the paper's Eq. 1) or in none.
        """
        points = np.asarray(points)
        valid = np.asarray(valid, dtype=bool)
        n = points.shape[0]
        if points.ndim != 4 or points.shape[1:] != self.shape[1:] + (3,) or valid.shape != points.shape[:-1] \
                or self._t + n > self.shape[0]:
            raise InputError(f"points has shape {points.shape} and valid {valid.shape} but expected "
                             f"(n, {self.shape[1]}, {self.shape[2]}, 3) and (n, {self.shape[1]}, {self.shape[2]}) "
                             f"with at most {self.shape[0] - self._t} frames left")
        if node_cost is not None:
            node_cost = np.asarray(node_cost)
            if node_cost.shape != valid.shape:
                raise InputError(f"node_cost has shape {node_cost.shape} but expected {valid.shape}")
        if n == 0 or self.shape[2] == 0:
            if n:
                self._blocks.append((self._t, np.zeros((n,) + self.shape[1:], self._dtype),
                                     np.zeros((n, self.shape[1]), bool), np.zeros((n, self.shape[1]), self._dtype)))
            self._t += n
            return
        pred, any_valid, best, last_valid = self._sweep(points, valid, node_cost)
        self._blocks.append((self._t, pred, any_valid, best))
        self._t += n
        self._last_valid = last_valid
        self._settle()

    def _sweep(self, points: NDArray[Any], valid: NDArray[np.bool_], node_cost: NDArray[Any] | None
               ) -> tuple[NDArray[Any], NDArray[np.bool_], NDArray[Any], NDArray[np.bool_]]:
        n, n_joints, n_cand = valid.shape
        n_valid = valid.sum(axis=2)
        any_valid = n_valid > 0
        # Slots: the valid candidates first (the same count for every point of the block, the most
        # any has, never less than before); where that is all of them, the candidates as they are.
        # With a beam narrower than that: the beam's candidates of least node cost, in index order.
        self.width = width = max(self.width, int(n_valid.max()))
        if self.beam and node_cost is not None and self.beam < width:
            self.width = width = self.beam
            key = np.where(valid, node_cost, np.inf)
            order = np.sort(np.argpartition(key, width - 1, axis=2)[:, :, :width], axis=2)
            ok, pts, node = _gather_slots(order, valid, points, node_cost)
        elif width < n_cand:
            order = np.argsort(~valid, axis=2, kind="stable")[:, :, :width]
            ok, pts, node = _gather_slots(order, valid, points, node_cost)
        else:
            order, ok, pts, node = None, valid, points, node_cost
        node = np.zeros(ok.shape, np.float32) if node is None else node.astype(np.float32)
        node[~ok] = np.inf
        # Distances by one small product per step: [-2b, 1, |b|^2] . [a, |a|^2, 1] = |a - b|^2
        # (b: slot of frame t, a: slot of frame t-1), in float32 on coordinates centred on frame
        # t's candidates (so no digits are lost), with the predecessors along the contiguous axis.
        # (Rows of invalid slots hold whatever they hold: their costs are inf.)
        rows_now = np.empty((n, n_joints, 5, width), dtype=np.float32)
        rows_prev = np.empty((n, n_joints, 5, width), dtype=np.float32)
        last = self._carry(width)
        for c0 in range(0, n, _CHUNK):
            c1 = min(c0 + _CHUNK, n)
            last = _distance_rows(pts[c0:c1], ok[c0:c1], last, rows_now[c0:c1], rows_prev[c0:c1])
        best_prev = np.empty((n, n_joints, width), dtype=np.intp)
        accs = np.empty((n, n_joints, width), dtype=np.float32)
        d = np.empty((n_joints, width, width), dtype=np.float32)      # (J, k_now, k_prev)
        flat = np.arange(n_joints * width) * width
        acc = None if self._last is None else self._last["acc"]
        last_any = None if self._last is None else self._last["any"]
        for k in range(n):
            if acc is None:                                  # the trial's first frame
                accs[0] = acc = node[0]
                best_prev[0] = 0
                continue
            np.matmul(rows_now[k].transpose(0, 2, 1), rows_prev[k], out=d)
            np.abs(d, out=d)            # rounding can make a zero distance slightly negative
            np.sqrt(d, out=d)
            d += acc[:, None, :]
            b = d.argmin(axis=2)
            best_prev[k] = b
            reach = d.ravel()[flat + b.ravel()].reshape(n_joints, width)
            cont = any_valid[k - 1] if k else last_any
            assert cont is not None                  # set with acc, from the previous block
            # Costs are kept relative to the layer's best: only differences matter.
            reach -= np.where(cont, reach.min(axis=1), 0.0)[:, None]
            accs[k] = acc = np.where(cont[:, None], node[k] + reach, node[k])
        # Slots back to candidate indices.
        best_slot = accs.argmin(axis=2)
        prev_idx = _prev_candidates(best_prev, order, None if self._last is None else self._last["order"])
        if order is None:
            pred = prev_idx.astype(self._dtype)
            best = best_slot.astype(self._dtype)
        else:
            pred = np.zeros((n, n_joints, n_cand), dtype=self._dtype)
            np.put_along_axis(pred, order, prev_idx.astype(self._dtype), axis=2)
            best = np.take_along_axis(order, best_slot[..., None], axis=2)[..., 0].astype(self._dtype)
        assert last is not None                 # n >= 1 frames were prepared
        self._last = {"pts": last[0], "ok": last[1], "order": None if order is None else order[-1],
                      "acc": acc, "any": any_valid[-1]}
        if order is None:
            last_valid = ok[-1]
        else:                                   # the last frame's vertices: valid and in a slot
            last_valid = np.zeros((n_joints, n_cand), dtype=bool)
            np.put_along_axis(last_valid, order[-1], ok[-1], axis=1)
        return pred, any_valid, best, last_valid

    def _carry(self, width: int) -> tuple[NDArray[Any], NDArray[Any]] | None:
        """The previous frame's (points, validity) in slots, padded to ``width`` (padding: invalid)."""
        if self._last is None:
            return None
        pts, ok, acc = self._last["pts"], self._last["ok"], self._last["acc"]
        pad = width - ok.shape[1]
        if pad:
            pts = np.pad(pts, ((0, 0), (0, pad), (0, 0)))
            ok = np.pad(ok, ((0, 0), (0, pad)))
            self._last["acc"] = np.pad(acc, ((0, 0), (0, pad)), constant_values=np.inf)
            if self._last["order"] is not None:
                self._last["order"] = np.pad(self._last["order"], ((0, 0), (0, pad)))
        return pts, ok

    # -- deciding frames ---------------------------------------------------
    def _frames(self, t: int) -> tuple[NDArray[Any], NDArray[np.bool_], NDArray[Any]]:
        """Predecessors (J, S), any valid (J,) and best candidate (J,) of frame ``t`` (undecided)."""
        for t0, pred, any_valid, best in reversed(self._blocks):
            if t >= t0:
                return pred[t - t0], any_valid[t - t0], best[t - t0]
        raise IndexError(t)

    def _settle(self) -> None:
        """Decide the frames before the point where every survivor of the latest frame meets."""
        last = self._t - 1
        n_joints, n_cand = self.shape[1:]
        joints = np.arange(n_joints)
        assert self._last_valid is not None     # a block was swept
        alive = self._last_valid.copy()                               # (J, S) survivors of the last frame
        cur = np.broadcast_to(np.arange(n_cand), (n_joints, n_cand)).copy()
        meet_t = np.full(n_joints, -1, dtype=np.int64)
        meet_c = np.full(n_joints, -1, dtype=np.int64)
        stop = max(int(self._decided.min()), last - _LOOKBACK)
        for t in range(last, stop - 1, -1):
            pred, any_valid, _ = self._frames(t)
            open_ = meet_t < 0
            lo = np.where(alive, cur, n_cand).min(axis=1)
            hi = np.where(alive, cur, -1).max(axis=1)
            # Met: one candidate left, or none (no valid candidate: a segment break at t).
            met = open_ & ((lo == hi) | ~any_valid)
            meet_t[met] = t
            meet_c[met] = np.where(any_valid[met], lo[met], -1)
            if (meet_t >= 0).all() or t == stop:
                break
            cur = pred[joints[:, None], cur].astype(np.int64)
        found = meet_t >= self._decided
        if found.any():
            self._trace(np.where(found, meet_t, -1), meet_c)
        self._drop()

    def _trace(self, start_t: NDArray[np.int64], start_c: NDArray[np.int64]) -> None:
        """Decide, per joint, frames ``_decided[j]`` .. ``start_t[j]`` by walking back from
        candidate ``start_c[j]`` of frame ``start_t[j]`` (-1: none there; ``start_t`` -1: skip)."""
        n_joints = self.shape[1]
        joints = np.arange(n_joints)
        cur = np.zeros(n_joints, dtype=np.int64)
        top = int(start_t.max())
        low = int(self._decided[start_t >= 0].min()) if (start_t >= 0).any() else top + 1
        nxt_any = None
        nxt_pred = None
        for t in range(top, low - 1, -1):
            pred, any_valid, best = self._frames(t)
            on = (start_t >= t) & (self._decided <= t)
            begin = start_t == t
            if nxt_pred is not None and nxt_any is not None:
                end = any_valid & ~nxt_any
                follow = nxt_pred[joints, cur]
                cur = np.where(end, best, follow).astype(np.int64)
            cur = np.where(begin, np.where(start_c >= 0, start_c, 0), cur)
            here = any_valid & ~(begin & (start_c < 0))
            self._choice[t, on] = np.where(here, cur, -1)[on]
            cur = np.where(here, cur, 0)
            nxt_any, nxt_pred = any_valid, pred
        done = start_t >= 0
        self._decided[done] = start_t[done] + 1

    def _drop(self) -> None:
        """Forget the blocks whose frames are decided for every joint."""
        first = int(self._decided.min())
        self._blocks = [b for b in self._blocks if b[0] + b[1].shape[0] > first]
        held = sum(b[1].shape[0] for b in self._blocks)
        self.peak_frames = max(self.peak_frames, held)

    def finish(self) -> NDArray[np.int64]:
        """The choices, once every frame was given.

        Returns
        -------
        choice : ndarray of int, shape (n_frames, n_joints)
            Index of the chosen candidate; -1 where a frame has no valid candidate.
        """
        n_frames, n_joints, n_cand = self.shape
        if self._t != n_frames:
            raise InputError(f"{self._t} frames were given but the path was set up for {n_frames}")
        if n_frames and n_cand and (self._decided < n_frames).any():
            _, any_valid, best = self._frames(n_frames - 1)
            open_ = self._decided < n_frames
            start_c = np.where(any_valid, best.astype(np.int64), -1)
            self._trace(np.where(open_, n_frames - 1, -1), start_c)
        self._blocks = []
        return self._choice.astype(np.int64)


def _gather_slots(order: NDArray[Any], valid: NDArray[np.bool_], points: NDArray[Any], node_cost: NDArray[Any] | None
                  ) -> tuple[NDArray[np.bool_], NDArray[Any], NDArray[Any] | None]:
    """Validity (n, J, w), points (n, J, w, 3) and node costs (n, J, w) of the slots ``order``
    (n, J, w) picks from the candidates (axis 2): one flat index for all three (take_along_axis
    builds an index grid per call, 3x slower here)."""
    n, n_joints, n_cand = valid.shape
    flat = (order + (np.arange(n * n_joints, dtype=np.intp) * n_cand).reshape(n, n_joints, 1)).ravel()
    ok = valid.reshape(-1)[flat].reshape(order.shape)
    pts = points.reshape(-1, points.shape[-1])[flat].reshape(order.shape + points.shape[-1:])
    node = None if node_cost is None else node_cost.reshape(-1)[flat].reshape(order.shape)
    return ok, pts, node


def _prev_candidates(best_prev: NDArray[np.intp], order: NDArray[Any] | None, last_order: NDArray[Any] | None) -> NDArray[np.intp]:
    """Candidate index (n, J, width) of the best predecessor slot of each slot.

    ``order`` (n, J, width) maps this block's slots to candidates and ``last_order`` (J, width)
    those of the previous block's last frame; None for either: slots are the candidates.
    """
    out = best_prev.copy() if order is None else np.empty_like(best_prev)
    if order is not None:
        out[1:] = np.take_along_axis(order[:-1], best_prev[1:], axis=2)
        out[0] = best_prev[0] if last_order is None else np.take_along_axis(last_order, best_prev[0], axis=1)
    elif last_order is not None:
        out[0] = np.take_along_axis(last_order, best_prev[0], axis=1)
    return out


def _distance_rows(pts: NDArray[Any], ok: NDArray[np.bool_], last: tuple[NDArray[Any], NDArray[Any]] | None, rows_now: NDArray[np.float32],
                   rows_prev: NDArray[np.float32]) -> tuple[NDArray[Any], NDArray[Any]]:
    """Fill the float32 distance rows of a chunk of frames; returns its last (points, validity).

    pts (f, J, w, 3) and ok (f, J, w) in slots; ``last`` the previous frame's, or None.
    ``rows_now`` and ``rows_prev`` (f, J, 5, w), component-major: [-2b, 1, |b|^2] of each slot
    b of a frame and [a, |a|^2, 1] of each slot a of the frame before, both taken about the
    mean of the frame's valid candidates in float64, then in float32 (so no digits are lost).
    The rows of invalid slots are finite and meaningless: their costs are inf.
    """
    count = np.maximum(ok.sum(axis=2), 1)
    sq_now = np.zeros(ok.shape, np.float32)
    sq_prev = np.zeros(ok.shape, np.float32)
    for k in range(3):
        x = np.where(ok, pts[..., k], 0.0)                                            # (f, J, w) float64
        centre = (x.sum(axis=2) / count)[..., None]
        now = (x - centre).astype(np.float32)
        prev = np.empty_like(now)
        prev[1:] = (x[:-1] - centre[1:]).astype(np.float32)
        prev[0] = 0.0 if last is None else (last[0][..., k] - centre[0]).astype(np.float32)
        np.multiply(now, np.float32(-2.0), out=rows_now[:, :, k])
        rows_prev[:, :, k] = prev
        sq_now += now * now
        sq_prev += prev * prev
    rows_now[:, :, 3] = 1.0
    rows_now[:, :, 4] = sq_now
    rows_prev[:, :, 3] = sq_prev
    rows_prev[:, :, 4] = 1.0
    return np.where(ok[-1][..., None], pts[-1], 0.0), ok[-1]
