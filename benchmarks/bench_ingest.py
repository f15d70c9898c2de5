"""Ingest benchmark: 100 demonstrations of 10 s at 1 kHz, from CSV and from ROS 2 bags.

Prints demonstrations per second and the ratio of the ingest time to ``numpy.loadtxt`` reading
the same CSV data (the floor a hand-written reader would reach), measured in the same run.
Target: ingest from CSV no slower than 2x that floor.

    python benchmarks/bench_ingest.py            # 100 demos x 10 s x 1 kHz
    python benchmarks/bench_ingest.py --quick    # 10 demos x 2 s (smoke test)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ks_cli.config import load_hand  # noqa: E402
from ks_cli.demos.ingest import IngestOptions, ingest  # noqa: E402
from ks_cli.demos.model import Demonstration  # noqa: E402
from ks_cli.demos.rosbag import write_bag  # noqa: E402
from ks_cli.io.demos import save_demos  # noqa: E402


def make_demos(n: int, duration: float, rate: float, seed: int = 0) -> list[Demonstration]:
    hand = load_hand()
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * rate)) + 1) / rate
    demos = []
    for i in range(n):
        w = rng.uniform(0.2, 1.0, 6)
        q = hand.nominal + 0.3 * np.sin(2 * np.pi * w * t[:, None]) + rng.normal(0, 0.003, (t.size, 6))
        demos.append(Demonstration(f"bench_{i:03d}", t, q, hand.joints))
    return demos


def write_csvs(folder: Path, demos: list[Demonstration]) -> list[Path]:
    folder.mkdir()
    paths = []
    for d in demos:
        p = folder / f"{d.name}.csv"
        np.savetxt(p, np.column_stack([d.t, d.q]), delimiter=",", fmt="%.6f", header="t," + ",".join(d.joints),
                   comments="")
        paths.append(p)
    return paths


def timed(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smoke mode: 10 demonstrations of 2 s")
    ap.add_argument("--json", action="store_true", help="print the numbers as one JSON object")
    args = ap.parse_args(argv)
    n, duration, src_rate = (10, 2.0, 1000.0) if args.quick else (100, 10.0, 1000.0)
    repeat = 1 if args.quick else 2
    hand = load_hand()
    demos = make_demos(n, duration, src_rate)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        csv_paths = write_csvs(tmp / "csv", demos)
        bag_dir = tmp / "bags"
        bag_dir.mkdir()
        t0 = time.perf_counter()
        for d in demos:
            write_bag(bag_dir / d.name, [d], ros=2, storage="mcap", phase_topic=None, demo_topic=None)
        t_write_bag = time.perf_counter() - t0
        opts = IngestOptions(rate=100.0)

        def floor() -> None:
            for p in csv_paths:
                np.loadtxt(p, delimiter=",", skiprows=1)

        def run(folder: Path, out: Path):
            def go() -> None:
                res = ingest([folder], hand, opts)
                save_demos(out, res.demos, hand, rate=opts.rate, config=opts.to_dict(), inputs=res.inputs, force=True)
                assert len(res.demos) == n
            return go

        # warm-up: imports (pyarrow, rosbags, h5py) and first-call costs are not part of the rate
        ingest([csv_paths[0], bag_dir / demos[0].name], hand, opts)
        np.loadtxt(csv_paths[0], delimiter=",", skiprows=1)
        t_floor = timed(floor, repeat)
        t_csv = timed(run(tmp / "csv", tmp / "csv.h5"), repeat)
        t_bag = timed(run(bag_dir, tmp / "bag.h5"), repeat)
        size_csv = sum(p.stat().st_size for p in csv_paths)
    res = {
        "demos": n, "duration_s": duration, "source_rate_hz": src_rate, "samples_per_demo": demos[0].n_samples,
        "csv_bytes": size_csv, "loadtxt_s": t_floor, "ingest_csv_s": t_csv, "ingest_bag_s": t_bag,
        "csv_demos_per_s": n / t_csv, "bag_demos_per_s": n / t_bag, "loadtxt_demos_per_s": n / t_floor,
        "csv_ratio_to_loadtxt": t_csv / t_floor, "bag_ratio_to_loadtxt": t_bag / t_floor,
        "bag_write_s": t_write_bag,
    }
    if args.quick and not args.json:
        print("(smoke mode: fixed per-run costs such as the HDF5 file and fsync dominate; ratios are not the target)")
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"ingest benchmark: {n} demonstrations x {duration:g} s at {src_rate:g} Hz "
              f"({demos[0].n_samples} samples x 6 joints each, CSV {size_csv / 1e6:.1f} MB), resampled to 100 Hz, "
              f"written to demos.h5; best of {repeat}")
        print(f"  numpy.loadtxt floor (CSV)   {t_floor:8.3f} s  {n / t_floor:8.1f} demos/s")
        print(f"  ks ingest from CSV          {t_csv:8.3f} s  {n / t_csv:8.1f} demos/s  "
              f"ratio to loadtxt {t_csv / t_floor:5.2f} (target <= 2)")
        print(f"  ks ingest from ROS 2 bags   {t_bag:8.3f} s  {n / t_bag:8.1f} demos/s  "
              f"ratio to loadtxt {t_bag / t_floor:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
