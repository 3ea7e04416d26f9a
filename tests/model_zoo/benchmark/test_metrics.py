"""The frozen metric against hand-computed confusion matrices."""

from __future__ import annotations

import math

import pytest
import torch

from model_zoo.benchmark import Confusion, confusion, logits_to_classes
from model_zoo.benchmark.metrics import IGNORE_INDEX, METRIC_VERSION, pooled
from model_zoo.errors import ModelError


def _t(rows):
    return torch.tensor(rows)


def test_hand_computed_matrix():
    gt = _t([[1, 1, 0, 0], [1, 0, 0, IGNORE_INDEX]])
    pred = _t([[1, 0, 1, 0], [1, 0, 1, 1]])
    c = confusion(pred, gt)
    # tp: (0,0), (1,0); fn: (0,1); fp: (0,2), (1,2); tn: (0,3), (1,1); (1,3) ignored
    assert c == Confusion(tp=2, fp=2, fn=1, tn=2)
    m = c.metrics()
    assert m["accuracy"] == pytest.approx(4 / 7)
    assert m["precision"] == pytest.approx(2 / 4)
    assert m["recall"] == pytest.approx(2 / 3)
    assert m["iou"] == pytest.approx(2 / 5)
    assert m["f1"] == pytest.approx(2 * 2 / (2 * 2 + 2 + 1))
    p, r = m["precision"], m["recall"]
    assert m["f1"] == pytest.approx(2 * p * r / (p + r))
    assert m["f1"] == pytest.approx(2 * m["iou"] / (1 + m["iou"]))


def test_no_traversable_pixels():
    gt = torch.zeros(3, 4, dtype=torch.long)
    right = confusion(torch.zeros(3, 4, dtype=torch.long), gt)
    assert right == Confusion(tn=12)
    assert right.accuracy == 1.0
    for name in ("precision", "recall", "iou", "f1"):
        assert math.isnan(getattr(right, name)), name  # undefined, not 0 or 1
    wrong = confusion(torch.ones(3, 4, dtype=torch.long), gt)
    assert wrong == Confusion(fp=12)
    assert (wrong.accuracy, wrong.precision, wrong.iou, wrong.f1) == (0.0, 0.0, 0.0, 0.0)
    assert math.isnan(wrong.recall)


def test_all_traversable():
    gt = torch.ones(2, 5, dtype=torch.long)
    perfect = confusion(torch.ones(2, 5, dtype=torch.long), gt)
    assert perfect == Confusion(tp=10)
    assert perfect.metrics() == {
        "accuracy": 1.0,
        "precision": 1.0,
        "recall": 1.0,
        "iou": 1.0,
        "f1": 1.0,
    }
    none = confusion(torch.zeros(2, 5, dtype=torch.long), gt)
    assert none == Confusion(fn=10)
    assert (none.accuracy, none.recall, none.iou, none.f1) == (0.0, 0.0, 0.0, 0.0)
    assert math.isnan(none.precision)


def test_pooled_not_averaged():
    # two frames: per-image IoU mean (1.0 + 0.0) / 2 = 0.5, pooled 90 / 100 = 0.9
    a = Confusion(tp=90, tn=10)
    b = Confusion(fn=10, tn=90)
    assert (a + b).iou == pytest.approx(90 / 100)
    assert pooled({"low": a, "high": b}) == a + b


def test_levels_add_up_to_overall():
    g = torch.Generator().manual_seed(0)
    gt = torch.randint(0, 2, (6, 8, 9), generator=g)
    pred = torch.randint(0, 2, (6, 8, 9), generator=g)
    levels = ["low", "low", "medium", "high", "high", "high"]
    parts: dict[str, Confusion] = {}
    for i, lv in enumerate(levels):
        parts[lv] = parts.get(lv, Confusion()) + confusion(pred[i], gt[i])
    assert pooled(parts) == confusion(pred, gt)


def test_decision_rule_and_upsampling():
    logits = torch.zeros(1, 2, 2, 2)
    logits[0, 1, 0, 0] = 1.0  # traversable wins
    logits[0, 0, 1, 1] = 1.0  # non-traversable wins; the other two are ties
    assert logits_to_classes(logits).tolist() == [[[1, 0], [0, 0]]]
    up = logits_to_classes(
        torch.stack([torch.full((3, 4), -1.0), torch.full((3, 4), 1.0)])[None], (6, 8)
    )
    assert up.shape == (1, 6, 8)
    assert bool(up.all())
    with pytest.raises(ModelError, match=r"\(B, 2, H, W\)"):
        logits_to_classes(torch.zeros(1, 3, 2, 2))


def test_bad_inputs_rejected():
    with pytest.raises(ModelError, match="prediction is"):
        confusion(torch.zeros(2, 2), torch.zeros(2, 3, dtype=torch.long))
    with pytest.raises(ModelError, match="values"):
        confusion(torch.zeros(2, 2), torch.full((2, 2), 255))
    with pytest.raises(ModelError, match="non-negative"):
        Confusion(tp=-1)


def test_constants_agree_with_the_data_side():
    from tomd_datasets.dataset.loading import IGNORE_INDEX as data_ignore

    assert data_ignore == IGNORE_INDEX
    assert METRIC_VERSION == "1.0"
