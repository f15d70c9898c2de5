"""`ks_cli.control.fast_numpy`: numpy's kernels without the wrappers give the public functions' bits."""

from __future__ import annotations

import numpy as np
import pytest

from ks_cli.control.fast_numpy import clip, einsum, solve


@pytest.mark.parametrize("m", [3, 6])
def test_solve_is_np_linalg_solve_bit_for_bit(m):
    rng = np.random.default_rng(m)
    for _ in range(200):
        J = rng.normal(size=(m, 7)) * 10.0 ** rng.uniform(-3, 1)
        A = J @ J.T + 0.02 ** 2 * np.eye(m)            # the DLS system of `ik.dls_step`
        b = rng.normal(size=m)
        x = solve(A, b)
        assert x.dtype == np.float64 and x.shape == (m,)
        assert np.array_equal(x, np.linalg.solve(A, b))
    A = rng.normal(size=(4, 4))
    assert np.allclose(A @ solve(A, np.arange(4.0)), np.arange(4.0))   # a general (non-symmetric) system


def test_solve_of_a_singular_matrix_raises_like_numpy():
    with np.errstate(invalid="ignore"), pytest.raises(np.linalg.LinAlgError):
        solve(np.zeros((3, 3)), np.ones(3))


def test_solve_with_a_matrix_right_hand_side_is_numpys():
    A = np.array([[2.0, 1.0], [1.0, 3.0]])
    B = np.array([[1.0, 0.0], [0.0, 1.0]])
    assert np.array_equal(solve(A, B), np.linalg.solve(A, B))


@pytest.mark.parametrize("spec,shapes", [("pij,pj->pi", [(5, 3, 3), (5, 3)]), ("pji,pj->pi", [(5, 3, 3), (5, 3)]),
                                         ("fij,fi->j", [(5, 3, 6), (5, 3)]), ("lij,lj->li", [(11, 3, 3), (11, 3)])])
def test_einsum_is_np_einsum_bit_for_bit(spec, shapes):
    rng = np.random.default_rng(1)
    for _ in range(50):
        ops = [rng.normal(size=s) for s in shapes]
        assert np.array_equal(einsum(spec, *ops), np.einsum(spec, *ops))
        # a Fortran-ordered operand (an integer-array column gather) too
        f = np.asfortranarray(ops[1])
        assert np.array_equal(einsum(spec, ops[0], f), np.einsum(spec, ops[0], f))


def test_clip_is_np_clip():
    rng = np.random.default_rng(2)
    x, lo = rng.normal(size=(200, 7)), rng.normal(size=7) - 1.0
    hi = lo + rng.uniform(0.0, 2.0, size=7)
    assert np.array_equal(clip(x, lo, hi), np.clip(x, lo, hi))
    assert np.array_equal(clip(x, -0.5, 0.5), np.clip(x, -0.5, 0.5))
    assert clip(np.array([3.0, -3.0, 0.25]), -1.0, 1.0).tolist() == [1.0, -1.0, 0.25]


def test_clip_floats_is_np_clip():
    from ks_cli.control.fast_numpy import clip_floats

    rng = np.random.default_rng(3)
    for _ in range(200):
        x, lo = rng.normal(size=6), -np.abs(rng.normal(size=6))
        hi = np.abs(rng.normal(size=6))
        got = clip_floats(x.tolist(), lo.tolist(), hi.tolist())
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, np.clip(x, lo, hi))
