"""Matching of pose estimates to ground-truth instances exactly as bop_toolkit's
``pose_matching.match_poses`` (docs/design.md, "Metrics and protocols").

Within one *group* (an image and an object id) the caller keeps the top ``inst_count``
estimates by score (ties: file order, as Python's stable ``sorted(..., reverse=True)``).
Then, **for each threshold separately**, estimates are taken in descending score order and
each matches the **unmatched** valid GT instance with the lowest error **among those strictly
below the threshold** (ties: the first GT); an estimate with no such GT matches nothing at
that threshold. The recall at a threshold is the number of matches over the number of targets.

This differs from a threshold-free rule (match to the nearest GT, then test the error)
whenever a group has two or more GT instances and two or more estimates: a higher-scored
estimate just outside the threshold takes nothing there and leaves the GT to the next one.

- :func:`match_at`: the matched pairs at one threshold (per pair, since thresholds depend on
  the object's diameter); :func:`count_at`: matches per group.
- :func:`effective_errors`: per group, the sorted thresholds at which the number of matches
  reaches 1, 2, ... (the "error" of each matched instance as a function of the threshold);
  used for AUC curves. Exact whenever the match count grows monotonically with the threshold
  (always for groups with one GT or one estimate).
- :func:`greedy_match`: :func:`match_at` with an infinite threshold (the matching used for the
  mean rotation / translation errors of matched targets).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["PairTable", "count_at", "effective_errors", "greedy_match", "match_at"]


class PairTable:
    """Candidate (estimate, GT) pairs, sorted by group, then estimate rank (score order), then GT.

    ``group`` (M,) int64 group index of each pair; ``est`` (M,) int64 estimate index (into the
    evaluated estimates, already in score order within a group); ``gt`` (M,) int64 GT instance
    index (GT order within a group = bop_toolkit's ``gt_id`` order). Every estimate of a group
    is paired with every valid GT of the group.
    """

    def __init__(self, group: npt.NDArray[np.int64], est: npt.NDArray[np.int64], gt: npt.NDArray[np.int64]):
        self.group = np.asarray(group, dtype=np.int64)
        self.est = np.asarray(est, dtype=np.int64)
        self.gt = np.asarray(gt, dtype=np.int64)
        self._layout: tuple[np.ndarray, ...] | None = None

    def __len__(self) -> int:
        return len(self.est)

    def layout(self) -> tuple[np.ndarray, ...]:
        """Runs: ``est_start`` (first pair of each estimate), ``n_gt_of_est``,
        ``grp_start_est`` (first estimate of each group run), ``n_est_of_grp``, ``grp_id``
        (group index of each group run)."""
        if self._layout is None:
            m = len(self)
            est_start = np.flatnonzero(np.r_[True, self.est[1:] != self.est[:-1]]) if m else np.zeros(0, int)
            n_gt_of_est = np.diff(np.r_[est_start, m])
            grp_of_est = self.group[est_start]
            grp_start_est = (
                np.flatnonzero(np.r_[True, grp_of_est[1:] != grp_of_est[:-1]]) if m else np.zeros(0, int)
            )
            n_est_of_grp = np.diff(np.r_[grp_start_est, len(est_start)])
            self._layout = (est_start, n_gt_of_est, grp_start_est, n_est_of_grp, grp_of_est[grp_start_est])
        return self._layout


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for each start ``s`` and count ``c``."""
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(starts, counts) + offsets


def _segment_argmin(idx: np.ndarray, seg: np.ndarray, values: np.ndarray) -> np.ndarray:
    """For pair indices ``idx`` split in segments ``seg`` (contiguous, sorted), the index of the
    lowest value of each segment (first on ties)."""
    order = np.lexsort((idx, values, seg))
    first = np.r_[True, seg[order][1:] != seg[order][:-1]]
    return idx[order][first]


def match_at(
    pairs: PairTable, errors: npt.NDArray[np.float64], thresholds: npt.ArrayLike
) -> npt.NDArray[np.int64]:
    """Indices (into ``pairs``, sorted) of the pairs matched at a threshold, bop_toolkit's rule.

    ``errors`` (M,) float64 (``+inf`` allowed); ``thresholds``: a scalar or (M,) per pair (e.g.
    0.1 × the diameter of the pair's object). A pair can match only if ``error < threshold``.
    Groups with one GT or one estimate are resolved vectorised, the others by the greedy loop."""
    m = len(pairs)
    if m == 0:
        return np.zeros(0, np.int64)
    errors = np.asarray(errors, dtype=np.float64)
    th = np.broadcast_to(np.asarray(thresholds, dtype=np.float64), (m,))
    ok = errors < th
    est_start, n_gt_of_est, grp_start_est, n_est_of_grp, _ = pairs.layout()
    n_gt_of_grp = n_gt_of_est[grp_start_est]
    out: list[np.ndarray] = []
    # (a) one valid GT: the highest-scoring estimate within the threshold takes it.
    one_gt = n_gt_of_grp == 1
    if np.any(one_gt):
        starts = est_start[grp_start_est[one_gt]]
        counts = n_est_of_grp[one_gt]  # one pair per estimate
        idx = _ranges(starts, counts)
        seg = np.repeat(np.arange(len(starts)), counts)
        good = ok[idx]
        idx, seg = idx[good], seg[good]
        if len(idx):
            first = np.r_[True, seg[1:] != seg[:-1]]
            out.append(idx[first])
    # (b) one estimate, several GTs: the GT with the lowest error within the threshold.
    one_est = (n_est_of_grp == 1) & ~one_gt
    if np.any(one_est):
        starts = est_start[grp_start_est[one_est]]
        counts = n_gt_of_est[grp_start_est[one_est]]
        idx = _ranges(starts, counts)
        seg = np.repeat(np.arange(len(starts)), counts)
        good = ok[idx]
        if np.any(good):
            out.append(_segment_argmin(idx[good], seg[good], errors[idx[good]]))
    # (c) general groups: bop_toolkit's greedy loop.
    for g in np.flatnonzero(~one_gt & ~one_est).tolist():
        e_first = int(grp_start_est[g])
        taken: set[int] = set()
        for k in range(e_first, e_first + int(n_est_of_grp[g])):
            a = int(est_start[k])
            best, best_err = -1, np.inf
            for p in range(a, a + int(n_gt_of_est[k])):
                if not ok[p]:
                    continue
                gi = int(pairs.gt[p])
                if gi in taken:
                    continue
                if best < 0 or errors[p] < best_err:
                    best, best_err = p, errors[p]
            if best >= 0:
                taken.add(int(pairs.gt[best]))
                out.append(np.array([best], np.int64))
    res = np.concatenate(out).astype(np.int64) if out else np.zeros(0, np.int64)
    return np.sort(res)


def count_at(
    pairs: PairTable, errors: npt.NDArray[np.float64], thresholds: npt.ArrayLike, n_groups: int
) -> npt.NDArray[np.int64]:
    """Number of matches per group (``(n_groups,)`` int64) at the threshold(s); see :func:`match_at`."""
    sel = match_at(pairs, errors, thresholds)
    return np.bincount(pairs.group[sel], minlength=n_groups).astype(np.int64)


def effective_errors(
    pairs: PairTable, errors: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """``(group, value)`` arrays: for every group, the finite thresholds ``e_1 <= e_2 <= ...`` such
    that just above ``e_k`` the group has ``k`` matches under :func:`match_at`. ``recall(τ)`` of a
    set of groups is then ``#{value < τ} / targets`` (exact when each group's match count is
    monotone in the threshold: always for one GT or one estimate per group)."""
    m = len(pairs)
    if m == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    est_start, n_gt_of_est, grp_start_est, n_est_of_grp, grp_id = pairs.layout()
    n_gt_of_grp = n_gt_of_est[grp_start_est]
    groups: list[np.ndarray] = []
    values: list[np.ndarray] = []
    simple = (n_gt_of_grp == 1) | (n_est_of_grp == 1)
    if np.any(simple):
        # One match at most: it appears at the lowest error of the group.
        first_pair = est_start[grp_start_est]
        last_pair = np.r_[first_pair[1:], m]
        counts = (last_pair - first_pair)[simple]
        starts = first_pair[simple]
        idx = _ranges(starts, counts)
        seg = np.repeat(np.arange(len(starts)), counts)
        best = _segment_argmin(idx, seg, errors[idx])
        v = errors[best]
        fin = np.isfinite(v)
        groups.append(grp_id[simple][fin])
        values.append(v[fin])
    first_pair = est_start[grp_start_est]
    last_pair = np.r_[first_pair[1:], m]
    for g in np.flatnonzero(~simple).tolist():
        a, b = int(first_pair[g]), int(last_pair[g])
        sub = PairTable(pairs.group[a:b], pairs.est[a:b], pairs.gt[a:b])
        e = errors[a:b]
        cand = np.unique(e[np.isfinite(e)])
        have = 0
        for c in cand.tolist():
            n = len(match_at(sub, e, np.nextafter(c, np.inf)))
            while have < n:
                groups.append(np.array([grp_id[g]], np.int64))
                values.append(np.array([c], np.float64))
                have += 1
    if not groups:
        return np.zeros(0, np.int64), np.zeros(0, np.float64)
    return np.concatenate(groups).astype(np.int64), np.concatenate(values).astype(np.float64)


def greedy_match(pairs: PairTable, errors: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """Indices (into ``pairs``) matched with no threshold (:func:`match_at` at ``+inf``): each
    estimate in score order takes the unmatched GT with the lowest finite error."""
    return match_at(pairs, errors, np.inf)
