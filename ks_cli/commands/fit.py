"""``ks fit``: demos.h5 -> model.h5 (synergies, per-demonstration e(t), GMM/GMR references)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from ks_cli.commands._common import console, force_option, hand_option, json_option, out_option, print_json, seed_option
from ks_cli.errors import KsError


def parse_components(value: str) -> int | str:
    """``auto`` or a positive integer (the option ``--components``)."""
    v = str(value).strip().lower()
    if v == "auto":
        return "auto"
    try:
        n = int(v)
    except ValueError:
        raise KsError(f"--components must be a positive integer or 'auto', got {value!r}") from None
    if n < 1:
        raise KsError(f"--components must be a positive integer or 'auto', got {value!r}")
    return n


def parse_list(value: Optional[str]) -> list[str] | None:
    """Comma-separated names (None when not given)."""
    if value is None:
        return None
    items = [s.strip() for s in value.split(",") if s.strip()]
    return items or None


def fit(
    demos: Path = typer.Argument(..., help="Demonstrations artifact (demos.h5, from `ks ingest`)."),
    out: Path = out_option("model.h5", "Output synergy model artifact (HDF5). Default: model.h5."),
    variance: float = typer.Option(0.85, "--variance", help="Keep the fewest synergies whose cumulative explained "
                                                            "variance ratio (share of ||C||^2 about theta_0) is >= this "
                                                            "(0 < v <= 1). Default: 0.85."),
    n_synergies: Optional[int] = typer.Option(None, "--n-synergies", help="Keep exactly K synergies (overrides "
                                                                          "--variance; at most the joint count)."),
    nominal: str = typer.Option("config", "--nominal", help="Nominal posture theta_0 of Eq. 1: 'config' (the hand "
                                                            "config's nominal, rad) or 'mean' (mean posture: plain "
                                                            "PCA). Default: config."),
    components: str = typer.Option("auto", "--components", help="GMM components per reference: a positive integer "
                                                                "or 'auto' (lowest BIC in 1..--max-components). "
                                                                "Default: auto."),
    max_components: int = typer.Option(8, "--max-components", help="Largest count tried by --components auto. "
                                                                    "Default: 8."),
    points: int = typer.Option(100, "--points", help="GMR query times of each reference, equally spaced on the "
                                                     "normalised time [0, 1]. Default: 100."),
    samples: int = typer.Option(100, "--samples", help="Samples of each demonstration's e(t) on the common "
                                                       "normalised time grid. Default: 100."),
    velocity: bool = typer.Option(False, "--velocity/--no-velocity", help="Model e and de/dtau (velocity per unit "
                                                                         "normalised time) instead of e alone. "
                                                                         "Default: --no-velocity."),
    objects: Optional[str] = typer.Option(None, "--objects", help="Comma-separated object classes to use "
                                                                  "(default: all). One shared synergy subspace, one "
                                                                  "reference per object plus a pooled one."),
    reg_covar: float = typer.Option(1e-5, "--reg-covar", help="Added to every GMM covariance diagonal (units of "
                                                              "e squared). Default: 1e-5."),
    seed: int = seed_option(),
    force: bool = force_option(),
    as_json: bool = json_option(),
    hand_path: Optional[Path] = hand_option("joint order, nominal posture"),
) -> None:
    """Fit the synergy model: PCA synergies (Eq. 1), synergistic trajectories on a normalised time base,
    a GMM over (t, e) per object and pooled, and the GMR reference trajectories (t, mu, Sigma)."""
    import numpy as np

    from ks_cli.artifacts import check_output, input_record
    from ks_cli.config import load_hand
    from ks_cli.io.demos import load_demos
    from ks_cli.io.synergy_model import save_synergy_model
    from ks_cli.learning.model import fit_synergy_model
    from ks_cli.learning.phases import DERIVED_PHASES_NOTE

    check_output(out, force)
    comp = parse_components(components)
    if max_components < 1:
        raise KsError(f"--max-components must be >= 1, got {max_components}")
    if nominal not in ("config", "mean"):
        raise KsError(f"--nominal must be 'config' or 'mean', got {nominal!r}")
    if not (0.0 < variance <= 1.0):
        raise KsError(f"--variance must be in (0, 1], got {variance}")
    if points < 2 or samples < 3:
        raise KsError(f"--points must be >= 2 and --samples >= 3, got {points} and {samples}")
    if not (reg_covar >= 0.0):
        raise KsError(f"--reg-covar must be >= 0, got {reg_covar}")
    hand = load_hand(hand_path)
    demo_list, info = load_demos(demos)
    if len(demo_list) < 2:
        raise KsError(f"a synergy model needs at least 2 demonstrations, the file has {len(demo_list)}", demos)
    theta0 = hand.nominal if nominal == "config" else None
    try:
        with console.status("fitting synergies, GMMs and GMR references...", spinner="dots"):
            model = fit_synergy_model(
                demo_list, hand.joints, nominal=theta0, variance=variance, n_synergies=n_synergies,
                with_velocity=velocity, n_components=comp, candidates=range(1, max_components + 1),
                n_points=points, n_samples=samples, reg_covar=reg_covar, seed=seed, objects=parse_list(objects))
    except KsError as exc:
        raise KsError(f"{demos}: {exc}") from None
    model.config.update({"stage": "fit", "nominal": nominal, "hand_config": hand.source,
                         "max_components": max_components})
    save_synergy_model(out, model, inputs=[input_record(demos), input_record(hand.source)], seed=seed, force=force)
    evr = model.synergies.explained_variance_ratio_
    summary = {
        "out": str(out), "n_demos": model.trajectories.n_demos, "joints": list(model.joints),
        "n_synergies": model.n_synergies, "explained_variance_ratio": evr.tolist(),
        "cumulative_explained_variance": np.cumsum(evr).tolist(), "nominal": nominal,
        "nominal_posture": model.synergies.nominal_.tolist(), "with_velocity": velocity,
        "components": {name: ref.n_components for name, ref in model.references.items()},
        "shared_components": model.shared.n_components, "points": points, "seed": seed,
        "objects": model.objects,
        "e_g": {ref.name: (ref.e_g.tolist() if np.all(np.isfinite(ref.e_g)) else None)
                for ref in [*model.references.values(), model.shared]},
        "phases_derived": model.config.get("phases_derived", []),
        "phases_missing": model.config.get("phases_missing", []),
        "phases_note": DERIVED_PHASES_NOTE if model.config.get("phases_derived") else None,
    }
    if as_json:
        print_json(summary)
        return
    from rich.table import Table

    t1 = Table(title=f"{model.n_synergies} synergies (theta_0 = {nominal}) from {model.trajectories.n_demos} demos")
    t1.add_column("synergy")
    t1.add_column("explained variance", justify="right")
    t1.add_column("cumulative", justify="right")
    for j, (v, c) in enumerate(zip(evr, np.cumsum(evr))):
        t1.add_row(f"e{j + 1}", f"{100 * v:.2f} %", f"{100 * c:.2f} %")
    console.print(t1)
    t2 = Table(title="GMM/GMR references" + (" (BIC)" if comp == "auto" else ""))
    for col in ("reference", "demos", "components", "duration (s)", "e_g"):
        t2.add_column(col)
    for ref in [*model.references.values(), model.shared]:
        eg = ", ".join(f"{x:+.3f}" for x in ref.e_g) if np.all(np.isfinite(ref.e_g)) else "missing (no grasp phase)"
        t2.add_row(ref.name, str(len(ref.demo_names)), str(ref.n_components), f"{ref.duration:.2f}", eg)
    console.print(t2)
    if summary["phases_derived"]:
        console.print(f"grasp phases of {len(summary['phases_derived'])} demonstrations without phase labels "
                      f"{DERIVED_PHASES_NOTE}")
    if summary["phases_missing"]:
        console.print(f"warning: no closure found in {len(summary['phases_missing'])} demonstrations without phase "
                      f"labels ({', '.join(summary['phases_missing'][:5])}"
                      f"{', ...' if len(summary['phases_missing']) > 5 else ''}): their grasp end-points are missing")
    console.print(f"wrote {out}")


def register(app: typer.Typer) -> None:
    app.command("fit")(fit)
