"""Matching of pose estimates to ground truth, recall and average recall, as in BOP.

The rules (BOP toolkit: ``eval_calc_errors.py``, ``pose_matching.match_poses``,
``score.calc_localization_scores``, with BOP 2019's ``n_top = -1``):

* A GT instance is a **target** only if its ``visib_fract >= visib_gt_min`` (default 0.1).
  Less visible GT is neither counted nor matchable.
* Per (scene, image, object), only the estimates with the highest scores are kept, as many
  as there are targets of that object in that image (ties keep file order). An estimate of
  an object that has no target in the image is a false positive: it is dropped, never
  matched, and does not change recall.
* Kept estimates are matched greedily in decreasing score order; each takes the unmatched
  target with the lowest error, and only if the error is **strictly below** the threshold
  (for two-part errors such as (rotation, translation): both parts below their thresholds,
  and a later target replaces an earlier one only when both parts are lower).
* Recall = matched targets / targets (0 when there are no targets, as BOP does); it is
  computed separately at each threshold (the matching is redone per threshold), and the
  average recall AR is the mean over the thresholds.

The IoU recalls use the same matching with the IoU as a similarity: a match needs
``IoU >= threshold`` (the NOCS convention the IoU25/50/75 numbers come from) and the
target with the highest IoU is taken.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

#: Minimum visible fraction of a GT instance for it to be a target (BOP default).
VISIB_GT_MIN = 0.1
#: MSSD thresholds as fractions of the object diameter (BOP: np.arange(0.05, 0.51, 0.05)).
MSSD_FRACTIONS = np.arange(0.05, 0.51, 0.05)
#: MSPD thresholds in pixels for a 640-px-wide image (BOP: np.arange(5, 51, 5)).
MSPD_PX_640 = np.arange(5, 51, 5).astype(np.float64)
#: ADD / ADI absolute thresholds in metres: 1, 2, ..., 10 cm (the paper).
ADD_THRESHOLDS_M = np.arange(1, 11) * 0.01
#: ADD / ADI thresholds as fractions of the diameter for the normalised variant (0.01d..0.1d;
#: the classic ADD-0.1d is the last one).
ADD_FRACTIONS = np.arange(1, 11) * 0.01
#: Rotation (degrees) / translation (metres) thresholds of the four RT recalls.
RETE_THRESHOLDS = {
    "5deg2cm": (5.0, 0.02),
    "5deg5cm": (5.0, 0.05),
    "10deg2cm": (10.0, 0.02),
    "10deg5cm": (10.0, 0.05),
}


def mspd_thresholds_px(image_width: int) -> np.ndarray:
    """MSPD thresholds (pixels) scaled to the image width, as BOP does (``r * w / 640``)."""
    return MSPD_PX_640 * (float(image_width) / 640.0)


def top_estimates(scores: Sequence[float], n: int) -> np.ndarray:
    """Indices of the ``n`` highest scores, highest first; equal scores keep input order."""
    s = np.asarray(scores, dtype=np.float64)
    return np.argsort(-s, kind="stable")[:max(0, int(n))]


def greedy_match(errors: np.ndarray, thresholds: Sequence[float], strict: bool = True) -> np.ndarray:
    """Greedy BOP matching of estimates (rows, in decreasing score order) to targets (columns).

    ``errors``: (n_est, n_gt) or (n_est, n_gt, k) for k-part errors; ``thresholds``: (k,)
    in the errors' units. Returns (n_est,) the matched target index per estimate, -1 if none.
    With ``strict`` a match needs every part ``< threshold`` (BOP); otherwise ``<=``.
    Among the unmatched targets each estimate takes the one with the lowest error; a later
    target replaces the current choice only if all its parts are strictly lower.
    """
    err = np.asarray(errors, dtype=np.float64)
    if err.ndim == 2:
        err = err[..., None]
    thr = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    n_est, n_gt = err.shape[:2]
    used = np.zeros(n_gt, dtype=bool)
    matched = np.full(n_est, -1, dtype=np.int64)
    for i in range(n_est):
        best_gt, best = -1, thr
        for g in range(n_gt):
            if used[g]:
                continue
            e = err[i, g]
            if best_gt < 0 and not strict:
                ok = bool(np.all(e <= thr))
            else:
                ok = bool(np.all(e < best))
            if ok:
                best_gt, best = g, e
        if best_gt >= 0:
            used[best_gt] = True
            matched[i] = best_gt
    return matched


def count_matches(errors: np.ndarray, thresholds: Sequence[float], strict: bool = True) -> int:
    """Number of targets matched by :func:`greedy_match`."""
    if np.asarray(errors).size == 0:
        return 0
    return int(np.count_nonzero(greedy_match(errors, thresholds, strict) >= 0))


def recall(n_matched: int, n_targets: int) -> float:
    """``n_matched / n_targets``; 0.0 when there are no targets (as in the BOP toolkit)."""
    return float(n_matched) / float(n_targets) if n_targets > 0 else 0.0


@dataclass
class Group:
    """The estimates and targets of one object in one image, with their errors.

    ``n_targets``: number of targets (visible GT instances of ``obj_id`` in the image).
    ``errors[name]``: (n_kept, n_targets) or (n_kept, n_targets, k) errors of the kept
    estimates (rows in decreasing score order) against the targets (columns).
    """

    scene_id: int
    im_id: int
    obj_id: int
    n_targets: int
    n_estimates: int = 0
    errors: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class RecallCurve:
    """Recall at each threshold, overall and per object (``per_object[obj_id]`` (n_thr,))."""

    recalls: np.ndarray
    per_object: dict[int, np.ndarray]
    n_targets: int

    @property
    def average(self) -> float:
        """Average recall: the mean over thresholds."""
        return float(np.mean(self.recalls)) if len(self.recalls) else 0.0

    def object_average(self, obj_id: int) -> float:
        return float(np.mean(self.per_object[obj_id]))


def recall_curve(groups: Iterable[Group], name: str,
                 thresholds: Callable[[int], np.ndarray], strict: bool = True,
                 similarity: bool = False) -> RecallCurve:
    """Recall of error ``name`` at each threshold, overall and per object.

    ``thresholds(obj_id)`` gives (n_thr,) or (n_thr, k) thresholds for that object (the
    same count for every object). ``similarity=True`` for IoU-like values (higher is better,
    match when ``>= threshold``).
    """
    matched: dict[int, np.ndarray] = {}
    targets: dict[int, int] = {}
    thr_of: dict[int, np.ndarray] = {}
    singles: dict[int, list[np.ndarray]] = {}  # one kept estimate, one target: no matching needed
    for g in groups:
        if g.obj_id not in thr_of:
            thr = np.asarray(thresholds(g.obj_id), dtype=np.float64)
            thr_of[g.obj_id] = thr.reshape(len(thr), -1)
            matched[g.obj_id] = np.zeros(len(thr), dtype=np.int64)
            targets[g.obj_id] = 0
        targets[g.obj_id] += g.n_targets
        err = g.errors.get(name)
        if err is None or np.asarray(err).size == 0 or g.n_targets == 0:
            continue
        err = np.asarray(err, dtype=np.float64)
        if err.shape[0] == 1 and err.shape[1] == 1:
            singles.setdefault(g.obj_id, []).append(err.reshape(-1))
            continue
        for k, th in enumerate(thr_of[g.obj_id]):
            if similarity:
                # Highest similarity first and ">=": negate and match non-strictly.
                matched[g.obj_id][k] += count_matches(-err, -th, strict=False)
            else:
                matched[g.obj_id][k] += count_matches(err, th, strict=strict)
    for obj_id, rows in singles.items():
        e = np.stack(rows)[:, None, :]                   # (m, 1, k)
        th = thr_of[obj_id][None]                        # (1, n_thr, k)
        if similarity:
            ok = np.all(e >= th, axis=2)
        else:
            ok = np.all(e < th if strict else e <= th, axis=2)
        matched[obj_id] += ok.sum(axis=0)
    if not thr_of:
        return RecallCurve(np.zeros(0), {}, 0)
    total_t = sum(targets.values())
    total_m = sum(matched.values())
    per_obj = {o: np.array([recall(int(x), targets[o]) for x in matched[o]]) for o in matched}
    return RecallCurve(np.array([recall(int(x), total_t) for x in total_m]), per_obj, total_t)


def matched_counts(groups: Sequence[Group], name: str, thresholds: Callable[[int], np.ndarray],
                   strict: bool = True, similarity: bool = False) -> np.ndarray:
    """(n_groups, n_thr) int: targets of each group matched at each threshold of error ``name``.

    A group's matches never depend on another group, so the pooled recall of any multiset of
    groups is ``counts @ matched / counts @ n_targets`` (what a bootstrap over groups needs,
    without scoring each resample again).
    """
    rows = [np.rint(recall_curve([g], name, thresholds, strict, similarity).recalls * g.n_targets) for g in groups]
    return np.array(rows, dtype=np.int64).reshape(len(rows), -1)


def count_targets(visib_fracts: Sequence[float], visib_gt_min: float = VISIB_GT_MIN) -> int:
    """Number of GT instances that are targets: ``visib_fract >= visib_gt_min``."""
    return int(sum(1 for v in visib_fracts if float(v) >= visib_gt_min))


def group_targets(gt_obj_ids: Sequence[int], visib_fracts: Sequence[float],
                  visib_gt_min: float = VISIB_GT_MIN) -> dict[int, list[int]]:
    """For one image: object id -> indices of its GT instances that are targets."""
    out: dict[int, list[int]] = {}
    for k, (o, v) in enumerate(zip(gt_obj_ids, visib_fracts)):
        if float(v) >= visib_gt_min:
            out.setdefault(int(o), []).append(k)
    return out


def thresholds_by_object(values: Mapping[int, np.ndarray]) -> Callable[[int], np.ndarray]:
    """A ``thresholds`` callable for :func:`recall_curve` from a per-object table."""
    return lambda obj_id: values[obj_id]
