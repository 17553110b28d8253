"""`astro.vectors.cross` against numpy's own cross product (the reference it replaces)."""

import numpy as np
import pytest

from hybridorbit.astro.vectors import cross


@pytest.mark.parametrize("shape_a, shape_b", [((3,), (3,)), ((7, 3), (7, 3)), ((3,), (5, 3)),
                                              ((4, 1, 3), (1, 6, 3))])  # fmt: skip
def test_bit_identical_to_numpy(shape_a: tuple[int, ...], shape_b: tuple[int, ...]) -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(size=shape_a) * 7e6
    b = rng.normal(size=shape_b) * 7.5e3
    np.testing.assert_array_equal(cross(a, b), np.cross(a, b))


def test_right_handed_basis() -> None:
    x, y, z = np.eye(3)
    np.testing.assert_array_equal(cross(x, y), z)
    np.testing.assert_array_equal(cross(y, x), -z)


def test_refuses_other_than_three_vectors() -> None:
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        cross(np.ones(2), np.ones(2))
