"""BOP matching and recall: the edge cases, on error tables and through the pipeline."""

import numpy as np
import pytest

from nerfpose.eval import recall as RC
from nerfpose.eval.evaluate import (EvalConfig, GTInstance, ImageGT, build_object_model,
                                    evaluate_with_counts)
from nerfpose.eval.results import Estimate
from nerfpose.eval.symmetries import rotation_about_axis

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
CUBE_MM = np.array([[x, y, z] for x in (-50, 50) for y in (-50, 50) for z in (-50, 50)], dtype=float)
CUBE_INFO = {"diameter": 100 * np.sqrt(3), "min_x": -50, "min_y": -50, "min_z": -50,
             "size_x": 100, "size_y": 100, "size_z": 100}


def models(*obj_ids):
    return {o: build_object_model(o, CUBE_MM * 1e-3, CUBE_INFO) for o in obj_ids}


def est(obj_id, score, t, R=np.eye(3), im_id=0):
    return Estimate(0, im_id, obj_id, score, np.asarray(R, float), np.asarray(t, float))


def run(estimates, instances):
    img = ImageGT(0, 0, K, [GTInstance(o, np.eye(3), np.asarray(t, float), v) for o, t, v in instances])
    return evaluate_with_counts(estimates, [img], models(1, 2), 640, EvalConfig())


# ---- greedy matching on error tables ---------------------------------------------------
def test_an_error_exactly_at_the_threshold_does_not_count():
    assert RC.count_matches(np.array([[0.5]]), [0.5]) == 0
    assert RC.count_matches(np.array([[np.nextafter(0.5, 0)]]), [0.5]) == 1
    # Two-part errors need both parts strictly below.
    assert RC.count_matches(np.array([[[5.0, 0.01]]]), [5.0, 0.02]) == 0
    assert RC.count_matches(np.array([[[4.9, 0.01]]]), [5.0, 0.02]) == 1


def test_two_estimates_for_one_gt_only_one_matches():
    matched = RC.greedy_match(np.array([[0.1], [0.05]]), [0.5])
    assert matched.tolist() == [0, -1]  # the first (higher score) takes it


def test_each_estimate_takes_the_unmatched_gt_with_the_lowest_error():
    # Estimate 0 (higher score) prefers GT 1; estimate 1 then gets GT 0.
    assert RC.greedy_match(np.array([[0.3, 0.1], [0.2, 0.05]]), [0.5]).tolist() == [1, 0]
    # Greedy, not optimal: estimate 0 takes GT 0, leaving estimate 1 only a GT above threshold.
    assert RC.greedy_match(np.array([[0.1, 0.2], [0.05, 0.9]]), [0.5]).tolist() == [0, -1]


def test_similarity_matching_uses_greater_or_equal():
    g = RC.Group(0, 0, 1, n_targets=1, errors={"IoU": np.array([[0.5]])})
    assert RC.recall_curve([g], "IoU", lambda o: np.array([0.5]), similarity=True).recalls.tolist() == [1.0]
    assert RC.recall_curve([g], "IoU", lambda o: np.array([0.51]), similarity=True).recalls.tolist() == [0.0]


def test_top_estimates_keeps_highest_scores_and_file_order_on_ties():
    assert RC.top_estimates([0.2, 0.9, 0.5, 0.9], 3).tolist() == [1, 3, 2]


def test_targets_need_visib_fract_at_least_the_minimum():
    assert RC.count_targets([0.0, 0.0999, 0.1, 0.7]) == 2
    assert RC.group_targets([1, 1, 2, 1], [0.5, 0.05, 0.3, 0.1]) == {1: [0, 3], 2: [2]}
    assert RC.recall(0, 0) == 0.0


def test_mspd_thresholds_scale_with_image_width():
    assert RC.mspd_thresholds_px(640).tolist() == [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    assert RC.mspd_thresholds_px(1280).tolist() == [10, 20, 30, 40, 50, 60, 70, 80, 90, 100]


# ---- through the pipeline (real cube models) --------------------------------------------
def test_pipeline_two_estimates_for_one_gt_the_lower_score_one_is_not_evaluated():
    t = [0.0, 0.0, 0.5]
    exact = est(1, 0.4, t)
    wrong = est(1, 0.9, [0.3, 0.0, 0.5])   # higher score, 30 cm off
    res, counts = run([exact, wrong], [(1, t, 0.9)])
    # One target, so only the top-scoring estimate is kept: the wrong one. Recall 0.
    assert counts.n_targets == 1
    assert res["AR_MSSD"] == 0.0 and res["AR_ADD"] == 0.0
    res, _ = run([est(1, 0.9, t), est(1, 0.4, t)], [(1, t, 0.9)])
    assert res["AR_MSSD"] == 1.0  # 1 of 1 target, not 2 matches


def test_pipeline_estimate_of_an_absent_object_is_a_false_positive_never_a_match():
    t = [0.0, 0.0, 0.5]
    # Object 2 is not in the image; its estimate sits exactly on object 1's GT.
    res, counts = run([est(2, 1.0, t)], [(1, t, 0.9)])
    assert counts.n_false_positive == 1 and counts.n_targets == 1
    assert all(res[k] == 0.0 for k in ("AR_BOP", "AR_MSSD", "AR_ADD", "IoU25", "5deg5cm"))
    # Adding it next to a correct estimate of object 1 changes nothing.
    res, counts = run([est(2, 1.0, t), est(1, 0.5, t)], [(1, t, 0.9)])
    assert res["AR_BOP"] == 1.0 and counts.n_false_positive == 1


def test_pipeline_invisible_gt_is_not_a_target():
    t_vis, t_hidden = [0.0, 0.0, 0.5], [0.2, 0.0, 0.6]
    instances = [(1, t_hidden, 0.05), (1, t_vis, 0.6)]
    res, counts = run([est(1, 0.9, t_vis), est(1, 0.8, t_hidden)], instances)
    assert counts.n_targets == 1
    assert res["AR_MSSD"] == 1.0 and res["per_object"]["1"]["n_targets"] == 1
    # An estimate exactly on the hidden instance matches nothing.
    res, _ = run([est(1, 0.9, t_hidden)], instances)
    assert res["AR_MSSD"] == 0.0 and res["AR_ADD"] == 0.0


def test_pipeline_threshold_edges_at_known_errors():
    # A pure x shift of d: MSSD = ADD = d. d = 2 cm sits on the 2 cm ADD threshold only in
    # exact arithmetic; use 1.5 cm (passes 2..10 cm: 9 of 10) and 0.5 cm (all 10).
    t = np.array([0.0, 0.0, 0.5])
    for d, n_pass in ((0.015, 9), (0.005, 10), (0.105, 0)):
        res, _ = run([est(1, 1.0, t + [d, 0, 0])], [(1, t, 0.9)])
        assert res["AR_ADD"] == pytest.approx(n_pass / 10)
    # A rotation of 8 degrees about the camera z axis: 5 degree recalls fail, 10 pass.
    R8 = rotation_about_axis(np.radians(8.0), [0, 0, 1])
    res, _ = run([est(1, 1.0, t, R=R8)], [(1, t, 0.9)])
    assert (res["5deg2cm"], res["5deg5cm"], res["10deg2cm"], res["10deg5cm"]) == (0.0, 0.0, 1.0, 1.0)


def test_recall_of_single_pairs_equals_greedy_matching():
    rng = np.random.default_rng(5)
    groups, expected = [], np.zeros(3)
    thr = np.array([[5.0, 0.02], [10.0, 0.02], [10.0, 0.05]])
    for k in range(200):
        err = rng.uniform(0, 12, size=(1, 1, 2)) * [1.0, 0.005]
        groups.append(RC.Group(0, k, 1 + k % 2, n_targets=1, errors={"RETE": err}))
        expected += [RC.count_matches(err, th) for th in thr]
    groups.append(RC.Group(0, 999, 1, n_targets=2))  # two targets, no estimate
    curve = RC.recall_curve(groups, "RETE", lambda o: thr)
    assert curve.n_targets == 202
    assert curve.recalls.tolist() == pytest.approx((expected / 202).tolist())


def test_matched_counts_give_the_pooled_recall_of_any_multiset_of_groups():
    """What the experiment's bootstrap relies on: recall of resampled groups from per-group counts."""
    rng = np.random.default_rng(3)
    groups = []
    for i in range(12):  # groups of 1-3 targets and 0-4 estimates, two objects, errors around the thresholds
        n_t, n_e = int(rng.integers(1, 4)), int(rng.integers(0, 5))
        errors = {"E": rng.uniform(0, 1, (n_e, n_t))} if n_e else {}
        groups.append(RC.Group(0, i, 1 + i % 2, n_targets=n_t, n_estimates=n_e, errors=errors))
    thr = lambda o: np.linspace(0.05, 0.5 + 0.2 * o, 10)  # noqa: E731
    counts_per_group = RC.matched_counts(groups, "E", thr)
    n_targets = np.array([g.n_targets for g in groups])
    assert counts_per_group.shape == (12, 10) and (counts_per_group <= n_targets[:, None]).all()
    for _ in range(20):
        counts = np.bincount(rng.integers(0, 12, 12), minlength=12)
        picked = [g for g, c in zip(groups, counts) for _ in range(c)]
        want = RC.recall_curve(picked, "E", thr).recalls
        assert ((counts @ counts_per_group) / (counts @ n_targets)).tolist() == want.tolist()
