"""``ks simulate-scenes``, ``ks train-svm`` and ``ks perceive``: the perception stage's commands.

One module per command (`scenes`, `train_svm`, `perceive`), thin over `ks_cli.perception`; their
shared options live in `ks_cli.commands._perception_options`.
"""

from __future__ import annotations

import typer

from ks_cli.commands.perceive import perceive_cmd
from ks_cli.commands.scenes import simulate_scenes_cmd
from ks_cli.commands.train_svm import train_svm_cmd


def register(app: typer.Typer) -> None:
    app.command("simulate-scenes")(simulate_scenes_cmd)
    app.command("train-svm")(train_svm_cmd)
    app.command("perceive")(perceive_cmd)


__all__ = ["perceive_cmd", "register", "simulate_scenes_cmd", "train_svm_cmd"]
