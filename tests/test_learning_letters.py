"""The learning core on real human demonstrations: pbdlib's handwritten letter G.

The customary set-up of the original GMR/KMP demos (``../shared/real_demos/README.md``): the first 5
demonstrations, t = sample * 0.01 s, velocities by central differences, an 8-component GMM on
[t, x, y, vx, vy] initialised by time bins, GMR at 400 points, and KMP with the original code's
Gaussian kernel exp(-h d^2), h = 6 (length_scale = 1 / sqrt(2 h)), lam = 1, lam_cov = 60,
finite-difference step 0.001, position and velocity outputs.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from ks_cli.learning.gmm import GMM
from ks_cli.learning.kmp import KMP
from ks_cli.learning.metrics import pearson_r, rmse


def _letter(real_demos_dir: Path, letter: str = "G", n_demos: int = 5) -> list[np.ndarray]:
    path = real_demos_dir / "letters" / f"{letter}_demos_raw.csv"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    rows: dict[int, list[tuple[int, float, float]]] = {}
    with path.open() as fh:
        for r in csv.DictReader(fh):
            rows.setdefault(int(r["demo"]), []).append((int(r["sample"]), float(r["pos_x"]), float(r["pos_y"])))
    demos = []
    for d in sorted(rows)[:n_demos]:
        arr = np.array(sorted(rows[d]))
        t = arr[:, 0] * 0.01
        pos = arr[:, 1:]
        vel = np.gradient(pos, 0.01, axis=0)
        demos.append(np.column_stack([t, pos, vel]))
    return demos


@pytest.fixture(scope="module")
def letter_reference(real_demos_dir):
    demos = _letter(real_demos_dir)
    X = np.vstack(demos)
    gmm = GMM(n_components=8, init="time_bins", reg_covar=1e-6, random_state=0).fit(X)
    t = np.linspace(X[:, 0].min(), X[:, 0].max(), 400)
    mu, sigma = gmm.regress(t, input_dims=[0])
    return demos, t, mu, sigma


def _kmp(t, mu, sigma):
    h = 6.0
    return KMP(kernel="gaussian", length_scale=1.0 / np.sqrt(2 * h), lam=1.0, lam_cov=60.0, dt=0.001,
               with_velocity=True).fit(t, mu, sigma)


def test_gmr_follows_the_demonstrations(letter_reference):
    demos, t, mu, _ = letter_reference
    mean_demo = np.mean([d[:, 1:3] for d in demos], axis=0)
    gmr_at_demo_t = np.column_stack([np.interp(demos[0][:, 0], t, mu[:, j]) for j in range(2)])
    span = np.ptp(mean_demo, axis=0).max()
    assert rmse(mean_demo, gmr_at_demo_t) < 0.08 * span
    assert pearson_r(mean_demo, gmr_at_demo_t) > 0.98


def test_kmp_reproduces_the_letter_and_passes_via_points(letter_reference):
    _, t, mu, sigma = letter_reference
    kmp = _kmp(t, mu, sigma)
    mean, cov = kmp.predict(t, return_cov=True)
    span = np.ptp(mu[:, :2], axis=0).max()
    assert rmse(mu[:, :2], mean[:, :2]) < 0.02 * span          # reproduces the GMR letter
    assert pearson_r(mu[:, :2], mean[:, :2]) > 0.995
    assert np.all(np.linalg.eigvalsh(cov) > -1e-8)
    # via-points: a start point and a mid-course point far from the letter, with velocities
    via_t = np.array([t[0], 1.0])
    via_mu = np.array([[mu[0, 0] + 1.0, mu[0, 1] - 1.0, 0.0, 0.0],
                       [mu[200, 0] + 3.0, mu[200, 1] + 2.0, mu[200, 2], mu[200, 3]]])
    via_sigma = np.stack([1e-6 * np.eye(4)] * 2)
    kmp.add_via_points(via_t, via_mu, via_sigma)
    assert kmp.n_refactorizations_ == 0
    got = kmp.predict(via_t)
    np.testing.assert_allclose(got[:, :2], via_mu[:, :2], atol=1e-2)
    # the incremental update is the same model as a refit on the updated database
    ref = _kmp(kmp.t_, kmp.mu_, kmp.sigma_)
    np.testing.assert_allclose(kmp.predict(t), ref.predict(t), atol=1e-6 * span)
    # far from the via-points (the letter's last quarter) the trajectory is still the letter's
    far = t > 1.6
    assert rmse(mu[far, :2], kmp.predict(t[far])[:, :2]) < 0.05 * span
