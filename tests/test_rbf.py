"""RBF networks of Lemma 3: evaluation against the textbook formula, layout properties."""

import numpy as np
import pytest

from tiltquad.control.common import (
    ROTATIONAL_INPUTS,
    rotational_bank,
    rotational_networks,
    translational_network,
)
from tiltquad.rbf import RBFNetwork


def test_evaluation_matches_lemma3_formula():
    net = RBFNetwork.halton(64, [-1, -2, -3], [1, 2, 3], seed=3)
    rng = np.random.default_rng(0)
    xs = rng.uniform([-1.5, -2.5, -3.5], [1.5, 2.5, 3.5], (40, 3))
    batch = net(xs)
    for x, row in zip(xs, batch):
        # exp(-|x - mu|^2 / sigma^2) in normalised coordinates, no factor 2.
        xn = x / np.array([1, 2, 3])
        expected = np.exp(-np.sum((xn - net.centres) ** 2, axis=1) / net.widths**2)
        np.testing.assert_allclose(net(x), expected, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(row, expected, rtol=1e-12, atol=1e-300)


def test_node_at_its_centre_is_one():
    net = RBFNetwork.halton(10, [0, 0], [2, 4], seed=1)
    x = net.centres[4] * np.array([1, 2]) + np.array([1, 2])  # back to physical units
    assert net(x)[4] == pytest.approx(1.0, abs=1e-12)


def test_bank_equals_concatenated_networks():
    nets = rotational_networks(512, seed=5)
    bank = rotational_bank(512, seed=5)
    v = np.random.default_rng(2).uniform(-2, 2, 14)
    expected = np.concatenate([n.reference(v[i]) for n, i in zip(nets, ROTATIONAL_INPUTS)])
    np.testing.assert_allclose(bank(v), expected, rtol=1e-12, atol=1e-300)
    assert bank.size == 1536


def test_rotational_regressors_are_linearly_independent():
    # Open point 7: S11, S12, S13 must not make P1 singular by construction. Sample the
    # stacked regressor at many inputs: its Gram matrix must have full rank numerically.
    bank = rotational_bank(64, seed=0)
    rng = np.random.default_rng(1)
    rows = np.array([bank(rng.uniform(-2, 2, 14)) for _ in range(600)])
    s = np.linalg.svd(rows, compute_uv=False)
    assert s[-1] / s[0] > 1e-10, s[-1] / s[0]


def test_node_counts_and_bad_arguments():
    assert all(n.size == 512 for n in rotational_networks(512))
    assert translational_network(125).size == 125
    with pytest.raises(ValueError, match="at least 2 nodes"):
        RBFNetwork.halton(1, [0], [1])
    with pytest.raises(ValueError, match="hi > lo"):
        RBFNetwork.halton(4, [0, 1], [1, 1])
