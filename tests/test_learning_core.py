"""Closed-form tests of the learning core: synergies, GMM/GMR, kernels, KMP, Eq. 3, metrics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import subspace_angles
from scipy.stats import multivariate_normal

from ks_cli.errors import KsError
from ks_cli.learning.gmm import GMM, select_n_components
from ks_cli.learning.kernels import KERNEL_NAMES, cauchy, exponential, gaussian, get_kernel
from ks_cli.learning.kmp import KMP, fuse
from ks_cli.learning.metrics import pearson_r, rmse
from ks_cli.learning.synergies import Synergies


# ----------------------------------------------------------------------------- synergies
def test_pca_recovers_known_subspace_and_85_percent_count():
    rng = np.random.default_rng(0)
    J, k, n = 6, 2, 300
    basis, _ = np.linalg.qr(rng.normal(size=(J, k)))
    theta0 = np.array([0.75, 0.35, 0.6, 0.6, 0.6, 0.6])
    coef = rng.normal(size=(n, k)) * np.array([1.0, 0.6])
    postures = theta0 + coef @ basis.T
    syn = Synergies(variance_threshold=0.85).fit(postures, nominal=theta0)
    # noise-free rank-2 data: both directions are needed for 85 % and they span the true subspace
    assert syn.n_synergies_ == 2
    assert np.max(subspace_angles(syn.matrix_, basis)) < 1e-8
    assert np.isclose(syn.explained_variance_ratio_.sum(), 1.0)
    e = syn.transform(postures)
    np.testing.assert_allclose(syn.inverse_transform(e), postures, atol=1e-12)


def test_pca_threshold_count_is_the_fewest_reaching_it():
    rng = np.random.default_rng(1)
    J = 6
    Q, _ = np.linalg.qr(rng.normal(size=(J, J)))
    scales = np.array([3.0, 1.5, 1.0, 0.2, 0.1, 0.05])
    X = (rng.normal(size=(2000, J)) * scales) @ Q.T
    syn = Synergies(variance_threshold=0.85).fit(X)
    cum = np.cumsum(syn.explained_variance_ratio_all_)
    k = syn.n_synergies_
    assert cum[k - 1] >= 0.85 and (k == 1 or cum[k - 2] < 0.85)
    assert Synergies(n_synergies=4).fit(X).matrix_.shape == (J, 4)


def test_pca_bad_input():
    X = np.random.default_rng(2).normal(size=(10, 3))
    with pytest.raises(KsError, match="more than the 3 joints"):
        Synergies(n_synergies=4).fit(X)
    with pytest.raises(KsError, match="at least 2 postures"):
        Synergies().fit(X[:1])
    Xn = X.copy()
    Xn[3, 1] = np.nan
    with pytest.raises(KsError, match="NaN"):
        Synergies().fit(Xn)


# ----------------------------------------------------------------------------- GMM / GMR
def test_gmr_single_component_equals_gaussian_conditional():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    S = A @ A.T + 0.5 * np.eye(3)
    m = np.array([0.3, -1.0, 2.0])
    g = GMM.from_params(np.ones(1), m[None], S[None])
    xq = np.linspace(-1, 1, 7)
    mean, cov = g.regress(xq, input_dims=[0])
    gain = S[1:, :1] / S[0, 0]
    np.testing.assert_allclose(mean, m[1:] + (xq[:, None] - m[0]) * gain.T, atol=1e-12)
    np.testing.assert_allclose(cov, np.broadcast_to(S[1:, 1:] - gain @ S[:1, 1:], (7, 2, 2)), atol=1e-12)


def test_gmr_matches_brute_force_conditional_on_two_components():
    w = np.array([0.35, 0.65])
    means = np.array([[0.0, 1.0], [1.0, -0.5]])
    covs = np.array([[[0.3, 0.15], [0.15, 0.4]], [[0.2, -0.1], [-0.1, 0.3]]])
    g = GMM.from_params(w, means, covs)
    y = np.linspace(-6, 6, 24001)
    for x in (-0.3, 0.4, 0.9, 1.6):
        pts = np.column_stack([np.full_like(y, x), y])
        dens = sum(w[k] * multivariate_normal(means[k], covs[k]).pdf(pts) for k in range(2))
        dens /= np.trapezoid(dens, y)
        m_num = np.trapezoid(y * dens, y)
        v_num = np.trapezoid((y - m_num) ** 2 * dens, y)
        mean, cov = g.regress(np.array([x]))
        assert abs(mean[0, 0] - m_num) < 1e-6
        assert abs(cov[0, 0, 0] - v_num) < 1e-6


def test_gmm_em_recovers_mixture_and_bic_selects_it():
    rng = np.random.default_rng(4)
    a = rng.multivariate_normal([0.2, 1.0], [[0.01, 0.0], [0.0, 0.02]], size=400)
    b = rng.multivariate_normal([0.8, -1.0], [[0.01, 0.005], [0.005, 0.02]], size=600)
    X = np.vstack([a, b])
    g = GMM(n_components=2, random_state=0).fit(X)
    order = np.argsort(g.means_[:, 0])
    np.testing.assert_allclose(g.weights_[order], [0.4, 0.6], atol=0.03)
    np.testing.assert_allclose(g.means_[order], [[0.2, 1.0], [0.8, -1.0]], atol=0.03)
    gk = GMM(n_components=2, init="kmeans++", random_state=5).fit(X)
    np.testing.assert_allclose(np.sort(gk.means_[:, 0]), [0.2, 0.8], atol=0.03)
    best, scores = select_n_components(X, range(1, 5), criterion="bic", random_state=0)
    assert best == 2 and set(scores) == {1, 2, 3, 4}


def test_gmm_bad_input():
    with pytest.raises(KsError, match="n_samples >= n_components"):
        GMM(n_components=5).fit(np.random.default_rng(0).normal(size=(3, 2)))
    with pytest.raises(KsError, match="NaN"):
        GMM(n_components=1).fit(np.array([[0.0, np.nan], [1.0, 2.0]]))


# ----------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("name", KERNEL_NAMES)
def test_kernel_gram_symmetric_psd(name):
    t = np.sort(np.random.default_rng(5).uniform(0, 1, 60))
    K = get_kernel(name)(t, t, length_scale=0.2, signal_variance=1.3, alpha=0.7)
    assert np.allclose(K, K.T)
    assert np.linalg.eigvalsh(K).min() > -1e-10 * K.shape[0]
    assert np.allclose(np.diag(K), 1.3)


def test_kernel_closed_forms_and_bad_params():
    d = np.array([0.3])
    assert np.isclose(exponential(d, [0.0], length_scale=0.5)[0, 0], np.exp(-0.6))
    assert np.isclose(gaussian(d, [0.0], length_scale=0.5)[0, 0], np.exp(-0.18))
    assert np.isclose(cauchy(d, [0.0], length_scale=0.5, alpha=2.0)[0, 0], (1 + 0.09 / 1.0) ** -2)
    with pytest.raises(KsError, match="length_scale must be positive"):
        gaussian(d, d, length_scale=0.0)
    with pytest.raises(KsError, match="alpha must be positive"):
        cauchy(d, d, alpha=-1.0)


# ----------------------------------------------------------------------------- KMP
def _reference(N=40, O=2, seed=0, velocity=False):  # noqa: E741
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, N)
    k = O // 2 if velocity else O
    pos = np.column_stack([np.sin(2 * np.pi * (j + 1) * t / 2 + j) for j in range(k)])
    mu = np.column_stack([pos, np.gradient(pos, t, axis=0)]) if velocity else pos
    A = rng.normal(size=(N, O, O)) * 0.05
    sigma = np.einsum("nij,nkj->nik", A, A) + 0.01 * np.eye(O)
    return t, mu, sigma


def _dense_kmp(kmp: KMP, tq, lam, lam_cov, identity=False):
    """Eq. 2 by direct dense solves on the full matrices (no structure)."""
    t, mu, sigma = kmp.t_, kmp.mu_, kmp.sigma_
    N, O = mu.shape  # noqa: E741
    K = kmp._assemble(t, t)
    S = np.zeros((N * O, N * O))
    for n in range(N):
        S[n * O:(n + 1) * O, n * O:(n + 1) * O] = sigma[n]
    Ks = kmp._assemble(tq, t)
    A1 = K + lam * (np.eye(N * O) if identity else S)
    mean = (Ks @ np.linalg.solve(A1, mu.reshape(-1))).reshape(len(tq), O)
    A2 = K + lam_cov * S
    full = kmp._assemble(tq, tq) - Ks @ np.linalg.solve(A2, Ks.T)
    M = len(tq)
    cov = np.stack([full[m * O:(m + 1) * O, m * O:(m + 1) * O] for m in range(M)]) * N / lam_cov
    return mean, cov


@pytest.mark.parametrize("kernel,velocity,identity", [
    ("gaussian", False, False), ("cauchy", False, False), ("exponential", False, False),
    ("gaussian", True, False), ("cauchy", True, False), ("gaussian", False, True)])
def test_kmp_equals_dense_solve_of_eq2(kernel, velocity, identity):
    t, mu, sigma = _reference(N=30, O=4 if velocity else 2, velocity=velocity)
    kmp = KMP(kernel=kernel, length_scale=0.15, lam=0.5, lam_cov=3.0, with_velocity=velocity,
              mean_regularizer="identity" if identity else "covariance").fit(t, mu, sigma)
    tq = np.linspace(-0.1, 1.1, 37)
    mean, cov = kmp.predict(tq, return_cov=True)
    dmean, dcov = _dense_kmp(kmp, tq, 0.5, 3.0, identity)
    np.testing.assert_allclose(mean, dmean, atol=1e-9)
    np.testing.assert_allclose(cov, dcov, atol=1e-9)
    assert kmp.jitter_ == {"mean": 0.0, "cov": 0.0}


@pytest.mark.parametrize("kernel", KERNEL_NAMES)
def test_kmp_tiny_lambda_reproduces_reference_means(kernel):
    t, mu, sigma = _reference(N=25, O=2)
    kmp = KMP(kernel=kernel, length_scale=0.1, lam=1e-8).fit(t, mu, sigma)
    np.testing.assert_allclose(kmp.predict(t), mu, atol=1e-5)


def test_kmp_via_point_is_passed_and_far_prediction_unchanged():
    t, mu, sigma = _reference(N=101, O=2)
    kmp = KMP(kernel="gaussian", length_scale=0.05, lam=1.0).fit(t, mu, sigma)
    far = np.linspace(0.0, 0.2, 21)
    before = kmp.predict(far)
    via_t, via_mu = 0.7234, np.array([1.5, -0.8])
    kmp.add_via_points([via_t], via_mu[None], 1e-8 * np.eye(2)[None], replace_within=0.001)  # appended
    assert kmp.t_.shape[0] == 102
    assert np.max(np.abs(kmp.predict([via_t])[0] - via_mu)) < 1e-3
    np.testing.assert_allclose(kmp.predict(far), before, atol=1e-4)
    kmp.add_via_points([1.0], np.array([[0.3, 0.2]]), 1e-8 * np.eye(2)[None])  # end-point: replaces
    assert kmp.t_.shape[0] == 102
    assert np.max(np.abs(kmp.predict([1.0])[0] - [0.3, 0.2])) < 1e-3


@pytest.mark.parametrize("velocity,lam_cov", [(False, None), (True, 5.0)])
def test_kmp_incremental_update_equals_refit(velocity, lam_cov):
    O = 4 if velocity else 2  # noqa: E741
    t, mu, sigma = _reference(N=50, O=O, velocity=velocity, seed=7)
    kw = dict(kernel="cauchy", length_scale=0.1, lam=0.7, lam_cov=lam_cov, with_velocity=velocity, alpha=1.5)
    kmp = KMP(**kw).fit(t, mu, sigma)
    tq = np.linspace(0, 1, 33)
    kmp.predict(tq, return_cov=True)      # factors the covariance system and caches the query blocks
    rng = np.random.default_rng(8)
    # replace, append, replace, append, replace, replace the appended one
    vt = np.array([0.0, 16.5 / 49, 25 / 49 + 0.002, 43.5 / 49, 1.0, 16.5 / 49 + 0.001])
    vmu = rng.normal(size=(6, O))
    vs = np.stack([1e-4 * np.eye(O) for _ in range(6)])
    kmp.add_via_points(vt[:3], vmu[:3], vs[:3], replace_within=0.005)
    kmp.add_via_points(vt[3:], vmu[3:], vs[3:], replace_within=0.005)
    assert kmp.n_refactorizations_ == 0 and kmp._mean_solver.ops
    assert kmp.t_.shape[0] == 52 and kmp.n_via_points_ == 6
    ref = KMP(**kw).fit(kmp.t_, kmp.mu_, kmp.sigma_)
    m1, c1 = kmp.predict(tq, return_cov=True)              # cached base blocks + low-rank corrections
    assert kmp._quad_cache is not None and kmp._quad_cache["tq"].shape == (33,)
    np.testing.assert_allclose(kmp.predict(tq[::2], return_cov=True)[1], ref.predict(tq[::2], return_cov=True)[1],
                               atol=1e-8)                  # other query times: no cache
    m2, c2 = ref.predict(tq, return_cov=True)
    np.testing.assert_allclose(m1, m2, atol=1e-8)
    np.testing.assert_allclose(c1, c2, atol=1e-8)


def test_kmp_bad_input():
    t, mu, sigma = _reference(N=10, O=2)
    with pytest.raises(KsError, match="lam must be positive"):
        KMP(lam=0.0).fit(t, mu, sigma)
    with pytest.raises(KsError, match="length_scale must be positive"):
        KMP(length_scale=-1).fit(t, mu, sigma)
    with pytest.raises(KsError, match="exponential kernel is not differentiable"):
        KMP(kernel="exponential", with_velocity=True).fit(t, np.hstack([mu, mu]), np.tile(np.eye(4), (10, 1, 1)))
    bad = mu.copy()
    bad[2, 0] = np.nan
    with pytest.raises(KsError, match="NaN"):
        KMP().fit(t, bad, sigma)
    kmp = KMP().fit(t, mu, sigma)
    with pytest.raises(KsError, match="outside the reference time range"):
        kmp.add_via_points([1.5], [[0.0, 0.0]], np.eye(2)[None])
    with pytest.raises(KsError, match="not fitted"):
        KMP().predict([0.1])


# ----------------------------------------------------------------------------- Eq. 3
def test_fuse_equal_priorities_is_product_of_gaussians():
    rng = np.random.default_rng(9)
    N, O = 5, 2  # noqa: E741
    refs = []
    for _ in range(3):
        A = rng.normal(size=(N, O, O))
        refs.append((rng.normal(size=(N, O)), np.einsum("nij,nkj->nik", A, A) + 0.1 * np.eye(O)))
    mu, sig = fuse(refs, [1.0, 1.0, 1.0])
    for n in range(N):
        P = sum(np.linalg.inv(s[n]) for _, s in refs)
        S = np.linalg.inv(P)
        np.testing.assert_allclose(sig[n], S, atol=1e-10)
        np.testing.assert_allclose(mu[n], S @ sum(np.linalg.inv(s[n]) @ m[n] for m, s in refs), atol=1e-10)
    # a reference with zero priority on every point is ignored
    mu2, _ = fuse([refs[0], refs[1]], [np.ones((N, O)), np.zeros((N, O))])
    np.testing.assert_allclose(mu2, refs[0][0], atol=1e-10)


# ----------------------------------------------------------------------------- metrics
def test_metrics_on_known_vectors():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    assert np.isclose(pearson_r(a, 2 * a + 1), 1.0)
    assert np.isclose(pearson_r(a, -a), -1.0)
    assert np.isclose(pearson_r(a, np.array([1.0, 3.0, 2.0, 4.0])), 0.8)
    assert np.isclose(rmse(a, a + np.array([1.0, -1.0, 1.0, -1.0])), 1.0)
    A = np.column_stack([a, a**2])
    P = np.column_stack([a + 1.0, a**2])
    np.testing.assert_allclose(rmse(A, P, per_dimension=True), [1.0, 0.0])
    np.testing.assert_allclose(pearson_r(A, P, per_dimension=True), [1.0, 1.0])
    assert np.isclose(rmse(A, P), np.sqrt(0.5))
    with pytest.raises(KsError, match="shapes differ"):
        rmse(a, a[:3])


def test_kmp_jitter_only_when_needed_and_recorded():
    t = np.array([0.0, 0.0, 0.5, 1.0])            # a duplicated time with zero covariance: K + lam Sigma is singular
    mu = np.array([[0.0], [0.0], [1.0], [0.5]])
    sigma = np.zeros((4, 1, 1))
    with pytest.warns(RuntimeWarning, match="jitter"):
        kmp = KMP(length_scale=0.3, lam=1.0).fit(t, mu, sigma)
    assert kmp.jitter_["mean"] > 0
    assert np.all(np.isfinite(kmp.predict(np.linspace(0, 1, 5))))
    ok = KMP(length_scale=0.3, lam=1.0).fit(t[1:], mu[1:], sigma[1:] + 0.01)
    assert ok.jitter_ == {"mean": 0.0, "cov": 0.0}


def test_kmp_update_paths_equal_refit_mean_only_change_and_refactor_threshold():
    t, mu, sigma = _reference(N=20, O=2, seed=11)
    kmp = KMP(length_scale=0.2, lam=0.5, lam_cov=2.0).fit(t, mu, sigma)
    kmp.add_via_points([t[3]], [[0.4, -0.4]], sigma[3][None])     # same time and covariance: only mu moves
    assert kmp.n_refactorizations_ == 0
    ref = KMP(length_scale=0.2, lam=0.5, lam_cov=2.0).fit(kmp.t_, kmp.mu_, kmp.sigma_)
    np.testing.assert_allclose(kmp.predict(t), ref.predict(t), atol=1e-10)
    # many replacements: the accumulated rank passes its threshold and the system is refactored
    rng = np.random.default_rng(12)
    kmp.add_via_points(t[5:17] + 0.001, rng.normal(size=(12, 2)), np.stack([1e-3 * np.eye(2)] * 12))
    assert kmp.n_refactorizations_ >= 1
    ref = KMP(length_scale=0.2, lam=0.5, lam_cov=2.0).fit(kmp.t_, kmp.mu_, kmp.sigma_)
    m1, c1 = kmp.predict(t, return_cov=True)
    m2, c2 = ref.predict(t, return_cov=True)
    np.testing.assert_allclose(m1, m2, atol=1e-8)
    np.testing.assert_allclose(c1, c2, atol=1e-8)
