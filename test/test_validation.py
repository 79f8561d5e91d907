"""Tests of canfield_ros.core.validation: what passes, what is refused, and how it is shown."""
import array
import math

import numpy as np
import pytest

from canfield_ros.core import validation as v


@pytest.mark.parametrize('value, text', [
    (np.float64(1.3), '1.3'),
    (np.int64(7), '7'),
    (np.bool_(True), 'True'),
    (np.array([1.0, np.nan]), '[1.0, nan]'),
    ([np.float32(0.5), 2], '[0.5, 2]'),
    (array.array('d', [1.0, 2.5]), '[1.0, 2.5]'),
    ('x', "'x'"),
    (object(), 'a object'),
])
def test_show_is_plain_python(value, text):
    assert v.show(value) == text


def test_show_shortens_long_arrays():
    text = v.show(np.arange(1000.0))
    assert text.endswith(', ...]') and text.count(',') == v.MAX_SHOWN_ITEMS
    assert 'shape (10, 100)' in v.show(np.zeros((10, 100)))


def test_number_and_finite():
    assert v.number('x', np.float32(0.5)) == 0.5 and type(v.number('x', 1)) is float
    assert math.isnan(v.number('x', math.nan))
    for bad in (True, '1', None, [1.0]):
        with pytest.raises(ValueError, match='x must be a number'):
            v.number('x', bad)
    with pytest.raises(ValueError, match=r'^x = inf is not finite$'):
        v.finite('x', np.float64(math.inf))


@pytest.mark.parametrize('check, good, bad, words', [
    (v.positive, 1e-9, 0.0, 'must be finite and > 0'),
    (v.positive, 2, math.inf, 'must be finite and > 0'),
    (v.non_negative, 0.0, -1e-12, 'must be finite and >= 0'),
    (v.non_negative, 3, math.nan, 'must be finite and >= 0'),
])
def test_sign_checks(check, good, bad, words):
    assert check('gain', good) == float(good)
    with pytest.raises(ValueError, match=f'gain = .* {words}'):
        check('gain', np.float64(bad))


def test_in_range_is_inclusive():
    assert v.in_range('t', 1.0, 0.0, 1.0) == 1.0
    assert v.in_range('t', 0, 0.0, 1.0) == 0.0
    with pytest.raises(ValueError, match=r'^t = 1.5 must lie in \[0, 1\]$'):
        v.in_range('t', np.float64(1.5), 0.0, 1.0)
    with pytest.raises(ValueError, match='must lie in'):
        v.in_range('t', math.nan, 0.0, 1.0)


def test_integer_in_range():
    assert v.integer_in_range('node id', np.uint8(5), 1, 127) == 5
    assert type(v.integer_in_range('node id', np.int64(5), 1, 127)) is int
    with pytest.raises(ValueError, match=r'^node id = 128 is outside \[1, 127\]$'):
        v.integer_in_range('node id', 128, 1, 127)
    with pytest.raises(ValueError, match='must be an integer, got bool True'):
        v.integer_in_range('node id', True, 0, 1)
    with pytest.raises(ValueError, match=r'must be an integer, got float64 2.0$'):
        v.integer_in_range('node id', np.float64(2.0), 0, 5)


def test_vector():
    result = v.vector('limits', (1, 2, 3), 3)
    assert result.dtype == np.float64 and result.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match=r'must have 3 values, got shape \(2,\)'):
        v.vector('limits', [1.0, 2.0], 3)
    with pytest.raises(ValueError, match=r'must have 3 values, got shape \(1, 3\)'):
        v.vector('limits', [[1.0, 2.0, 3.0]], 3)
    with pytest.raises(ValueError, match=r'^limits = \[1.0, nan, 3.0\] is not finite$'):
        v.vector('limits', np.array([1.0, np.nan, 3.0]), 3)
    with pytest.raises(ValueError, match='is not a sequence of numbers'):
        v.vector('limits', ['a', 'b', 'c'], 3)


def test_finite_array():
    assert v.finite_array('poses', np.zeros((4, 3)), last=3).shape == (4, 3)
    assert v.finite_array('x', 2.0).shape == ()
    with pytest.raises(ValueError, match=r'must have shape \(\.\.\., 3\), got shape \(4, 2\)'):
        v.finite_array('poses', np.zeros((4, 2)), last=3)
    big = np.zeros(10_000)
    big[-1] = np.inf
    with pytest.raises(ValueError, match='is not finite') as error:
        v.finite_array('poses', big)
    assert len(str(error.value)) < 200
