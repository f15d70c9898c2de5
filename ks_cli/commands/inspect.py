"""``ks inspect``: show any artifact's tree, shapes, dtypes, units and root attributes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.tree import Tree

from ks_cli.artifacts import describe_artifact
from ks_cli.commands._common import json_option, print_json


def _fmt_attr(value: Any, limit: int = 100) -> str:
    text = value if isinstance(value, str) else json.dumps(value, default=str)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _add(node: Tree, rows: list[dict[str, Any]], attrs: bool) -> None:
    for row in rows:
        if row["type"] == "group":
            child = node.add(f"[bold]{row['name']}/[/bold]")
            if attrs:
                for k, v in row["attrs"].items():
                    child.add(f"[dim]@{k} = {_fmt_attr(v)}[/dim]")
            _add(child, row["children"], attrs)
        else:
            shape = "x".join(str(s) for s in row["shape"]) or "scalar"
            units = f" [green]{row['units']}[/green]" if row.get("units") else ""
            node.add(f"{row['name']}  [cyan]{shape}[/cyan] {row['dtype']}{units}")


def inspect(
    path: Path = typer.Argument(..., help="Any ks artifact (HDF5)."),
    as_json: bool = json_option(),
    attrs: bool = typer.Option(True, "--attrs/--no-attrs", help="Show group attributes."),
) -> None:
    """Print an artifact's root attributes and its tree of groups and datasets (shape, dtype, units)."""
    desc = describe_artifact(path)
    if as_json:
        print_json(desc)
        return
    root = desc["attrs"]
    tree = Tree(f"[bold]{path}[/bold]  kind={root.get('ks_artifact')} schema={root.get('schema_version')}")
    meta = tree.add("[bold]root attributes[/bold]")
    for key in ("ks_artifact", "schema_version", "ks_version", "created_utc", "seed", "config", "inputs"):
        if key in root:
            meta.add(f"{key} = {_fmt_attr(root[key], 160)}")
    _add(tree, desc["children"], attrs)
    Console().print(tree)


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
