"""KMP benchmark: Cholesky-based `KMP` vs the dense explicit-inverse formulation of the original code.

For N reference points with O = 4 outputs (2 synergies with velocity, Gaussian kernel,
lam = 1, lam_cov = 60) it measures, in the same run:

* fit + predict (mean and covariance at M = 200 query times) of ``ks_cli.learning.kmp.KMP``
  against the dense formulation: ``numpy.linalg.inv`` of ``K + lam Sigma`` and of
  ``K + lam_cov Sigma`` (as the original MATLAB ``kmp_estimateMatrix_mean_var`` does), then
  ``k* inv(...) mu`` and ``N/lam_cov (k** - k* inv(...) k*^T)``: time ratio and max abs difference;
* one via-point added (replacing the reference point nearest in time, the usual case) and the
  mean re-predicted, as a ratio to a full refit + mean prediction on the updated database (and
  the same with the covariance re-predicted too);
* peak traced memory (tracemalloc) of the Cholesky fit + predict at the largest N.

Targets: faster than the dense inverse at every N; the via-point update at N = 1000 under 1/10
of a refit.

    python benchmarks/bench_kmp.py            # N = 200, 1000, 3000 (several minutes: the dense baseline)
    python benchmarks/bench_kmp.py --quick    # N = 100, 300 (smoke test)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ks_cli.learning.kmp import KMP  # noqa: E402

PARAMS = dict(kernel="gaussian", length_scale=1.0 / np.sqrt(12.0), lam=1.0, lam_cov=60.0, with_velocity=True,
              dt=1e-3)
M_QUERY = 200


def reference(N: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth 2-synergy reference with velocities: t (N,), mu (N, 4), sigma (N, 4, 4)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0, N)
    pos = np.column_stack([np.sin(2.0 * t), 0.5 * np.cos(3.0 * t)])
    vel = np.column_stack([2.0 * np.cos(2.0 * t), -1.5 * np.sin(3.0 * t)])
    A = 0.05 * rng.normal(size=(N, 4, 4))
    sigma = np.einsum("nij,nkj->nik", A, A) + 1e-3 * np.eye(4)
    return t, np.column_stack([pos, vel]), sigma


def dense(kmp: KMP, t, mu, sigma, tq):
    """The original formulation: explicit inverses of the full NO x NO matrices."""
    N, O = mu.shape  # noqa: E741
    K = kmp._assemble(t, t)
    S = np.zeros_like(K)
    for n in range(N):
        S[n * O:(n + 1) * O, n * O:(n + 1) * O] = sigma[n]
    inv1 = np.linalg.inv(K + PARAMS["lam"] * S)
    inv2 = np.linalg.inv(K + PARAMS["lam_cov"] * S)
    del K, S
    Ks = kmp._assemble(tq, t)
    mean = (Ks @ (inv1 @ mu.reshape(-1))).reshape(len(tq), O)
    W = Ks @ inv2
    M = len(tq)
    quad = np.einsum("man,mbn->mab", W.reshape(M, O, -1), Ks.reshape(M, O, -1))
    kss = kmp._assemble(tq[:1], tq[:1])
    return mean, (N / PARAMS["lam_cov"]) * (kss[None] - quad)


def timed(fn, repeat: int = 1):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run(sizes, via_n: int) -> dict:
    rows = []
    tq = np.linspace(0.0, 2.0, M_QUERY)
    for N in sizes:
        t, mu, sigma = reference(N)
        rep = 3 if N <= 1000 else 1

        def ks_fit_predict(t=t, mu=mu, sigma=sigma):
            k = KMP(**PARAMS).fit(t, mu, sigma)
            return k.predict(tq, return_cov=True)

        probe = KMP(**PARAMS).fit(t[:2], mu[:2], sigma[:2])
        # alternate the two so that a change of load on shared cores biases neither; best of `rep`
        t_ks = t_dense = np.inf
        for _ in range(rep):
            dt_ks, (m_ks, c_ks) = timed(ks_fit_predict)
            dt_dense, (m_d, c_d) = timed(lambda p=probe, a=t, b=mu, c=sigma: dense(p, a, b, c, tq))
            t_ks, t_dense = min(t_ks, dt_ks), min(t_dense, dt_dense)
        row = {"N": N, "NO": 4 * N, "ks_s": t_ks, "dense_inv_s": t_dense, "speedup": t_dense / t_ks,
               "max_abs_diff_mean": float(np.max(np.abs(m_ks - m_d))),
               "max_abs_diff_cov": float(np.max(np.abs(c_ks - c_d)))}
        rows.append(row)
        print(f"N={N:5d} (NO={4 * N:6d}): ks fit+predict {t_ks:8.3f} s   dense inv {t_dense:8.3f} s   "
              f"speed-up x{row['speedup']:.2f}   max|dmean| {row['max_abs_diff_mean']:.2e}   "
              f"max|dcov| {row['max_abs_diff_cov']:.2e}", flush=True)
    # via-point update vs refit
    t, mu, sigma = reference(via_n)
    vt = np.array([t[via_n // 2] + 0.1 * (t[1] - t[0])])
    vmu = np.array([[0.3, -0.2, 0.0, 0.0]])
    vs = 1e-6 * np.eye(4)[None]
    def update():
        k = KMP(**PARAMS).fit(t, mu, sigma)
        k.predict(tq, return_cov=True)
        t0 = time.perf_counter()
        k.add_via_points(vt, vmu, vs)
        k.predict(tq)
        t_mean = time.perf_counter() - t0
        k.predict(tq, return_cov=True)
        return t_mean, time.perf_counter() - t0, k

    t_upd = t_upd_cov = t_refit = t_refit_cov = np.inf
    for _ in range(3):      # alternated, best of 3 (shared cores)
        u_mean, u_cov, k_upd = update()
        t_upd, t_upd_cov = min(t_upd, u_mean), min(t_upd_cov, u_cov)
        dt, _ = timed(lambda k=k_upd: KMP(**PARAMS).fit(k.t_, k.mu_, k.sigma_).predict(tq))
        t_refit = min(t_refit, dt)
        dt, refit = timed(lambda k=k_upd: KMP(**PARAMS).fit(k.t_, k.mu_, k.sigma_).predict(tq, return_cov=True))
        t_refit_cov = min(t_refit_cov, dt)
    diff = float(np.max(np.abs(k_upd.predict(tq) - refit[0])))
    via = {"N": via_n, "update_mean_s": t_upd, "refit_mean_s": t_refit, "ratio_mean": t_upd / t_refit,
           "update_cov_s": t_upd_cov, "refit_cov_s": t_refit_cov, "ratio_with_cov": t_upd_cov / t_refit_cov,
           "max_abs_diff_vs_refit": diff}
    print(f"via-point at N={via_n}: update + re-predict mean {t_upd * 1e3:.1f} ms vs refit {t_refit * 1e3:.1f} ms "
          f"-> ratio {via['ratio_mean']:.3f} (target < 0.1); with covariance {via['ratio_with_cov']:.3f}; "
          f"max|d| vs refit {diff:.1e}", flush=True)
    # peak memory at the largest N
    N = max(sizes)
    t, mu, sigma = reference(N)
    tracemalloc.start()
    KMP(**PARAMS).fit(t, mu, sigma).predict(tq, return_cov=True)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    one = (4 * N) ** 2 * 8
    print(f"peak traced memory at N={N}: {peak / 2**20:.0f} MiB ({peak / one:.2f} x one {4 * N}x{4 * N} float64 "
          f"matrix of {one / 2**20:.0f} MiB)", flush=True)
    ok = all(r["speedup"] > 1.0 for r in rows) and (via["ratio_mean"] < 0.1 or via_n < 1000)
    return {"fit_predict": rows, "via_point": via, "peak_memory_MiB": peak / 2**20, "N_peak": N,
            "targets_met": bool(ok)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke test)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON object at the end")
    args = ap.parse_args(argv)
    sizes = (100, 300) if args.quick else (200, 1000, 3000)
    res = run(sizes, via_n=300 if args.quick else 1000)
    note = " (quick mode: the via-point target applies at N = 1000)" if args.quick else ""
    print(("targets met" if res["targets_met"] else "TARGETS NOT MET") + note, flush=True)
    if args.json:
        print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
