"""benchmarks.diagnosis: its hypotheses are a table, and a defect added to it is one entry.

On the synthetic scene of tests/builders.py (see test_grading.py).
"""

import numpy as np
import pytest

from builders import mc, synthetic_image
from builders import synthetic_reference
from gi_oracle.benchmarks import diagnosis
from gi_oracle.benchmarks.grading import GradeOptions, compare

FAST = GradeOptions(metrics=False)


@pytest.fixture(scope="module")
def reference():
    truth = synthetic_image()
    return synthetic_reference(truth)


def test_every_hypothesis_is_a_word_of_the_vocabulary():
    names = [h.diagnosis for h in diagnosis.HYPOTHESES]
    assert len(set(names)) == len(names)
    for h in diagnosis.HYPOTHESES:
        assert h.diagnosis in diagnosis.VOCABULARY and set(h.excludes) <= set(diagnosis.VOCABULARY), h
        assert h.stage in diagnosis.STAGES, h


def test_a_new_defect_is_one_entry(monkeypatch, reference):
    """Red and green swapped is no defect of the vocabulary: the image is only biased. With one
    entry (and its sentence) it is named, in its own words, and fixing it is worth its points."""
    swapped = mc(synthetic_image(), 16, seed=80)[..., [1, 0, 2]]
    before = compare(swapped, reference, options=FAST)
    assert "biased" in before.diagnoses and before.score < 90

    entry = diagnosis.Hypothesis("channel_order_grb", lambda step: [step.candidate(step.x[..., [1, 0, 2]])],
                                 undo=lambda x, info: x)
    monkeypatch.setattr(diagnosis, "HYPOTHESES", diagnosis.HYPOTHESES + (entry,))
    monkeypatch.setitem(diagnosis.VOCABULARY, "channel_order_grb", "Red and green are swapped: R, G, B in that order.")
    after = compare(swapped, reference, options=FAST)
    assert after.diagnoses == ["channel_order_grb"]
    assert after.score == before.score and after.score_if_fixed >= 95
    words = next(c.output for c in after.checks if c.name == "no_systematic_defect")
    assert "red and green are swapped (channel_order_grb)" in words, words
