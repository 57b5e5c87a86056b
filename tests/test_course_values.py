"""Comparing, describing and encoding the values a student's function returns."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rlcourse.course.values import Tolerance, decode, describe, encode, mismatch

TOL = Tolerance(rtol=1e-6, atol=1e-8)


def test_equal_values_match():
    assert mismatch(np.array([1.0, 2.0]), np.array([1.0, 2.0 + 1e-9]), TOL) is None
    assert mismatch((np.zeros(2), 3), (np.zeros(2), 3), TOL) is None
    assert mismatch(1.5, np.float32(1.5), TOL) is None
    assert mismatch(np.array([1.0]), torch.tensor([1.0]), TOL) is None


def test_shape_mismatch_is_reported_without_broadcasting():
    reason = mismatch(np.zeros(3), np.zeros((3, 1)), TOL)
    assert reason == "shape: expected (3,), got (3, 1)"


def test_value_mismatch_names_the_first_differing_entry():
    reason = mismatch(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.5, 3.5]), TOL)
    assert reason.startswith("values: 2 of 3 entries differ; first at index (1,): expected 2, got 2.5")


def test_integers_must_be_integers_and_exact():
    assert "expected integers" in mismatch(np.array([1, 6]), np.array([1.0, 6.0]), TOL)
    assert "differ" in mismatch(np.array([1, 6]), np.array([1, 7]), TOL)


def test_none_and_tuples_are_explained():
    assert "forget a `return`" in mismatch(np.zeros(2), None, TOL)
    assert mismatch((1.0, 2.0), (1.0,), TOL) == "expected 2 values, got 1"
    assert mismatch((np.zeros(2), np.ones(2)), (np.zeros(2), np.zeros(2)), TOL).startswith("values at [1]")
    assert "non-finite" in mismatch(np.zeros(2), np.array([np.nan, 0.0]), TOL)


def test_describe_gives_shape_and_dtype():
    assert describe(np.zeros((2, 3), dtype=np.float32)).endswith("(shape (2, 3), float32)")
    assert describe(3) == "3 (int)"


@pytest.mark.parametrize(
    "value",
    [
        np.arange(6, dtype=np.int64).reshape(2, 3),
        (np.float32(1.5), [1, 2.0, True], {"a": np.ones(2)}),
        float("inf"),
        None,
        "text",
    ],
)
def test_encoding_round_trips_through_json(value):
    back = decode(json.loads(json.dumps(encode(value))))
    assert mismatch(value, back, TOL) is None if value is not None else back is None


def test_decoding_refuses_object_arrays():
    data = encode(np.zeros(2))
    data["dtype"] = "|O"
    with pytest.raises(ValueError, match="refusing"):
        decode(data)


def test_encoding_refuses_arbitrary_objects():
    with pytest.raises(TypeError, match="cannot compare"):
        encode(object())
