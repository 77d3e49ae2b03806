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


def _scipy_halton(n, d, seed):
    from scipy.stats import qmc  # the oracle; the package itself never imports scipy.stats

    return qmc.Halton(d=d, scramble=True, seed=seed).random(n)


@pytest.mark.parametrize("d", [1, 2, 5, 6, 8, 11])
@pytest.mark.parametrize("seed", [0, 3, 2**40 + 7])
def test_scrambled_halton_matches_scipy(d, seed):
    from tiltquad.rbf import scrambled_halton

    n = 700  # past 3^5 and 5^4: the third digit of the small bases is scrambled too
    # Integer seeds, and generators spawned as the controllers spawn theirs.
    np.testing.assert_allclose(scrambled_halton(n, d, seed), _scipy_halton(n, d, seed),
                               rtol=0, atol=1e-12)
    ours = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
    theirs = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
    np.testing.assert_allclose(scrambled_halton(n, d, ours), _scipy_halton(n, d, theirs),
                               rtol=0, atol=1e-12)
    # Both spawn a child of the given generator and leave its own stream where it was.
    assert ours.bit_generator.seed_seq.n_children_spawned == 1
    assert theirs.bit_generator.seed_seq.n_children_spawned == 1
    assert ours.random() == theirs.random()


def test_network_centres_are_scipys_halton_points_on_the_box():
    # The centres of every controller network, as make_controller builds them.
    nets = [*rotational_networks(512, seed=4), translational_network(125, seed=4)]
    seqs = [*np.random.SeedSequence(4).spawn(3), np.random.SeedSequence(4).spawn(4)[3]]
    for net, seq in zip(nets, seqs):
        expected = 2.0 * _scipy_halton(net.size, net.input_dim, np.random.default_rng(seq)) - 1
        np.testing.assert_allclose(net.centres, expected, rtol=0, atol=2e-12)  # box side 2


def test_scrambled_halton_points_are_stratified():
    # Owen's scrambling permutes digits: the first b^k points of base b still fall one per
    # interval [j/b^k, (j+1)/b^k) in each coordinate.
    from tiltquad.rbf import scrambled_halton

    x = scrambled_halton(125, 3, seed=9)
    for j, base in enumerate((2, 3, 5)):
        count = base ** int(np.log(125) / np.log(base) + 1e-9)
        cells = np.floor(x[:count, j] * count).astype(int)
        assert sorted(cells) == list(range(count))
    with pytest.raises(TypeError, match="seed"):
        scrambled_halton(4, 2, seed=1.5)


@pytest.mark.parametrize("m, d", [(2, 1), (125, 6), (512, 5), (512, 8), (700, 11), (40, 13)])
def test_nearest_neighbour_distances_match_a_kd_tree(m, d):
    from scipy.spatial import cKDTree  # the oracle; the package does not import scipy.spatial

    from tiltquad.rbf import nearest_neighbour_distances, scrambled_halton

    points = 2.0 * scrambled_halton(m, d, seed=m + d) - 1.0
    got = nearest_neighbour_distances(points)
    expected = cKDTree(points).query(points, k=2)[0][:, 1]
    np.testing.assert_allclose(got, expected, rtol=1e-14, atol=0)
    # and the definition, pair by pair
    pairs = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    np.fill_diagonal(pairs, np.inf)
    np.testing.assert_allclose(got, pairs.min(axis=1), rtol=1e-14, atol=0)


def test_nearest_neighbour_of_a_duplicate_point_is_zero():
    from tiltquad.rbf import nearest_neighbour_distances

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 3.0]])
    np.testing.assert_allclose(nearest_neighbour_distances(points), [0.0, 1.0, 0.0, 3.0])
    # A lattice: every point has several nearest neighbours at the same distance (ties).
    axes = np.meshgrid(np.linspace(-1, 1, 9), np.linspace(-1, 1, 5), np.linspace(-1, 1, 3))
    lattice = np.stack(axes, axis=-1).reshape(-1, 3)
    np.testing.assert_allclose(nearest_neighbour_distances(lattice), np.full(135, 0.25),
                               rtol=1e-15)


def test_vectorisable_exp_is_within_one_ulp_of_libm():
    """The RBF bank's exp (`tiltquad._kernels.vexp`) against libm's, over the whole range
    including the subnormal results, with exp's answers at the edges (0, inf, NaN)."""
    import math

    from numba import njit

    from tiltquad._kernels import vexp

    @njit
    def many(x, out):
        for i in range(x.size):
            out[i] = vexp(x[i])

    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-745.0, 709.7, 20000), rng.uniform(-2.0, 2.0, 20000),
                        [0.0, -0.0, 1e-300, -1e-300, 709.78, -708.39, -744.4]])
    out = np.empty_like(x)
    many(x, out)
    ref = np.array([math.exp(v) for v in x])
    # libm's exp is within 1 ulp of exact on the platforms numpy supports; vexp within 1.
    assert np.all(np.abs(out - ref) <= 2 * np.spacing(ref))
    edges = np.array([-800.0, 720.0, -np.inf, np.inf, np.nan])
    out = np.empty_like(edges)
    many(edges, out)
    assert out[0] == 0.0 and out[1] == np.inf and out[2] == 0.0 and out[3] == np.inf
    assert np.isnan(out[4])
