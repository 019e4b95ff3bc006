"""Intervention cost functions."""

import numpy as np
import pytest

from haco_jax.human.costs import constant_cost, cosine_cost, get_cost_fn


def test_cosine_identical_is_zero_and_opposite_is_two():
    a = np.array([0.3, -0.7], np.float32)
    assert cosine_cost(a, a) == pytest.approx(0.0, abs=1e-7)
    assert cosine_cost(a, -a) == pytest.approx(2.0, abs=1e-7)


def test_cosine_orthogonal_and_scale_invariant():
    assert cosine_cost([1.0, 0.0], [0.0, 1.0]) == pytest.approx(1.0)
    assert cosine_cost([0.2, 0.1], [0.8, 0.4]) == pytest.approx(0.0, abs=1e-7)
    # 45 degrees
    assert cosine_cost([1.0, 0.0], [0.5, 0.5]) == pytest.approx(1 - np.sqrt(0.5))


def test_cosine_clips_before_comparing():
    # [5, 1] clips to [1, 1]: same direction as [0.5, 0.5]
    assert cosine_cost([5.0, 1.0], [0.5, 0.5]) == pytest.approx(0.0, abs=1e-7)
    assert cosine_cost([5.0, 1.0], [1.0, 0.2]) > 0.1


def test_cosine_zero_norm_is_zero():
    assert cosine_cost([0.0, 0.0], [1.0, -1.0]) == 0.0
    assert cosine_cost([1.0, -1.0], [1e-8, 0.0]) == 0.0


def test_cosine_returns_python_float_in_range():
    rng = np.random.default_rng(0)
    for _ in range(100):
        c = cosine_cost(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2))
        assert isinstance(c, float) and 0.0 <= c <= 2.0


def test_constant_and_lookup():
    assert constant_cost([0.1, 0.1], [0.1, 0.1]) == 1.0
    assert get_cost_fn("cosine") is cosine_cost
    assert get_cost_fn("constant") is constant_cost
    with pytest.raises(ValueError, match="cosine"):
        get_cost_fn("quadratic")
