"""A stored scenario's nesting bound by a table look-up per byte
(``scenario.read.nesting``): the depth of the brackets ``np.isin`` found, on any text."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from formflight.scenario.read import nesting


def _reference(text: str) -> int:
    raw = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    brackets = raw[np.isin(raw, np.frombuffer(b"[{]}", dtype=np.uint8))]
    step = np.where(np.isin(brackets, np.frombuffer(b"[{", dtype=np.uint8)), 1, -1)
    return int(np.cumsum(step.astype(np.int32)).max()) if step.size else 0


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=st.sampled_from(list('[]{}"a1,: é\u20ac\U0001f600')), max_size=300))
def test_the_nesting_is_that_of_the_brackets(text: str) -> None:
    assert nesting(text) == _reference(text)


def test_deep_and_flat_texts() -> None:
    assert nesting("[" * 300 + "]" * 300) == 300
    assert nesting('{"a": [1, 2, {"b": []}]}') == 4
    assert nesting("no brackets") == 0
    assert nesting("]]]") == _reference("]]]") == -1
