"""Every bad input of issue 2 through the CLI: exit code 2, one line on stderr naming the file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ks_cli.artifacts import SCHEMA_VERSIONS, file_sha256, write_artifact
from ks_cli.cli import main
from ks_cli.config import load_hand
from ks_cli.demos.model import Demonstration
from ks_cli.demos.rosbag import write_bag
from ks_cli.errors import KsError
from ks_cli.io.demos import load_demos

HAND = load_hand()
J = HAND.joints
HEADER = "t," + ",".join(J)


def rows(n: int = 20, scale: float = 1.0) -> list[str]:
    t = np.arange(n) / 10
    return [f"{t[i]:.2f}," + ",".join(f"{scale * (0.5 + 0.01 * i + 0.01 * j):.4f}" for j in range(6)) for i in range(n)]


def csv_file(tmp_path: Path, lines: list[str], name: str = "log.csv") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def fails(capsys, *args: str, names: Path | str, contains: str = "") -> str:
    """Run ``ks ingest ARGS``; assert exit code 2 and a one-line message naming `names`."""
    code = main(["ingest", *map(str, args)])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert str(names) in err, err
    assert contains.lower() in err.lower(), err
    return err


@pytest.fixture
def out(tmp_path: Path) -> Path:
    return tmp_path / "out" / "demos.h5"


@pytest.fixture(autouse=True)
def _out_dir(out: Path) -> None:
    out.parent.mkdir()


def test_missing_file(tmp_path, capsys, out):
    fails(capsys, tmp_path / "nope.csv", "--out", out, names=tmp_path / "nope.csv", contains="no such file")


def test_unknown_format(tmp_path, capsys, out):
    p = tmp_path / "log.xyz"
    p.write_text("hello")
    fails(capsys, p, "--out", out, names=p, contains="unknown format")
    fails(capsys, p, "--out", out, "--format", "pdf", names="--format", contains="unknown format")


def test_csv_without_time_column(tmp_path, capsys, out):
    p = csv_file(tmp_path, ["step," + ",".join(J)] + [r for r in rows()])
    fails(capsys, p, "--out", out, names=p, contains="no time column")


def test_csv_non_numeric_cell(tmp_path, capsys, out):
    lines = [HEADER] + rows()
    lines[5] = lines[5].replace("0.5", "abc", 1)
    p = csv_file(tmp_path, lines)
    err = fails(capsys, p, "--out", out, names=p, contains="non-numeric")
    assert "line 6" in err and "'abc" in err


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", ""])
def test_csv_nan_inf(tmp_path, capsys, out, bad):
    lines = [HEADER] + rows()
    cells = lines[4].split(",")
    cells[3] = bad
    lines[4] = ",".join(cells)
    p = csv_file(tmp_path, lines)
    err = fails(capsys, p, "--out", out, names=p)
    assert "line 5" in err and f"column '{J[2]}'" in err


def test_csv_ragged_and_empty(tmp_path, capsys, out):
    lines = [HEADER] + rows()
    lines[3] = lines[3] + ",0.1"
    p = csv_file(tmp_path, lines)
    fails(capsys, p, "--out", out, names=p, contains="line 4 has 8 cells")
    p = csv_file(tmp_path, [HEADER], name="empty.csv")
    fails(capsys, p, "--out", out, names=p, contains="no data rows")
    p = csv_file(tmp_path, [""], name="blank.csv")
    fails(capsys, p, "--out", out, names=p, contains="empty")


@pytest.mark.parametrize("kind", ["backwards", "repeat"])
def test_csv_timestamps_backwards_or_repeating(tmp_path, capsys, out, kind):
    lines = [HEADER] + rows()
    t_prev = lines[7].split(",")[0]
    cells = lines[8].split(",")
    cells[0] = t_prev if kind == "repeat" else "0.05"
    lines[8] = ",".join(cells)
    p = csv_file(tmp_path, lines)
    err = fails(capsys, p, "--out", out, names=p, contains="repeat" if kind == "repeat" else "backwards")
    assert "line 9" in err


def test_joint_count_and_names_mismatch(tmp_path, capsys, out):
    p = csv_file(tmp_path, ["t," + ",".join(J[:5])] + [",".join(r.split(",")[:6]) for r in rows()])
    fails(capsys, p, "--out", out, names=p, contains="lacks the hand joint(s) little")
    p = csv_file(tmp_path, ["t,a,b,c,d,e,f"] + rows(), name="foreign.csv")
    fails(capsys, p, "--out", out, names=p, contains="--joint-map")
    fails(capsys, p, "--out", out, "--joint-map", "a", names="--joint-map", contains="OLD=NEW")


def test_values_that_look_like_degrees(tmp_path, capsys, out):
    p = csv_file(tmp_path, [HEADER] + rows(scale=90.0))
    fails(capsys, p, "--out", out, names=p, contains="--degrees")


def test_unknown_phase_label(tmp_path, capsys, out):
    p = csv_file(tmp_path, [HEADER + ",phase"] + [r + ",squeeze" for r in rows()])
    fails(capsys, p, "--out", out, names=p, contains="unknown phase 'squeeze'")


def _demo() -> Demonstration:
    t = np.arange(50) / 50
    return Demonstration("d", t, np.tile(HAND.nominal, (50, 1)), J)


def test_bag_without_the_topic_lists_topics(tmp_path, capsys, out):
    path = write_bag(tmp_path / "b", [_demo()], ros=2, storage="mcap", topic="/hand_states")
    err = fails(capsys, path, "--out", out, names=path, contains="no topic '/joint_states'")
    assert "/hand_states (sensor_msgs/msg/JointState)" in err and "/phase" in err
    fails(capsys, path, "--out", out, "--topic", "/hand_states", "--phase-topic", "/nope", names=path,
          contains="no topic '/nope'")


@pytest.mark.parametrize("ros,storage", [(1, ""), (2, "mcap"), (2, "sqlite3")])
def test_empty_or_truncated_bag(tmp_path, capsys, out, ros, storage):
    name = "b.bag" if ros == 1 else "b"
    path = write_bag(tmp_path / name, [_demo()], ros=ros, storage=storage or "mcap")
    data = path if ros == 1 else next(f for f in path.iterdir() if f.suffix in (".mcap", ".db3"))
    blob = data.read_bytes()
    data.write_bytes(blob[: len(blob) // 3])
    fails(capsys, path, "--out", out, names=path)
    data.write_bytes(b"")
    fails(capsys, path, "--out", out, names=path)


def test_empty_topic_bag(tmp_path, capsys, out):
    path = write_bag(tmp_path / "e.bag", [], ros=1)
    fails(capsys, path, "--out", out, names=path, contains="no messages")


def test_truncated_or_foreign_hdf5(tmp_path, capsys, out):
    import h5py

    p = tmp_path / "foreign.h5"
    with h5py.File(p, "w") as fh:
        fh.create_dataset("images", data=np.zeros((2, 2)))
    fails(capsys, p, "--out", out, names=p, contains="not a robomimic file")
    blob = p.read_bytes()
    t = tmp_path / "trunc.h5"
    t.write_bytes(blob[: len(blob) // 2])
    fails(capsys, t, "--out", out, names=t, contains="truncated")
    g = tmp_path / "garbage.hdf5"
    g.write_bytes(b"not hdf5 at all")
    fails(capsys, g, "--out", out, names=g)


def _artifact(tmp_path: Path, kind: str) -> Path:
    return write_artifact(tmp_path / f"{kind}.h5", kind, {"x": np.zeros(3)})


def test_artifacts_of_the_wrong_kind_or_newer_schema(tmp_path, capsys, out, monkeypatch):
    p = _artifact(tmp_path, "synergy_model")
    with pytest.raises(KsError, match="synergy_model.*expected 'demos'") as exc:
        load_demos(p)
    assert str(p) in str(exc.value)
    fails(capsys, p, "--out", out, names=p, contains="artifact")
    monkeypatch.setitem(SCHEMA_VERSIONS, "demos", SCHEMA_VERSIONS["demos"] + 1)
    newer = _artifact(tmp_path, "demos")
    monkeypatch.undo()
    with pytest.raises(KsError, match="newer") as exc:
        load_demos(newer)
    assert str(newer) in str(exc.value)
    trunc = tmp_path / "t.h5"
    trunc.write_bytes(newer.read_bytes()[:500])
    with pytest.raises(KsError, match="truncated"):
        load_demos(trunc)


def test_failed_ingest_leaves_the_existing_output_untouched(tmp_path, capsys, out):
    good = csv_file(tmp_path, [HEADER] + rows(), name="good.csv")
    assert main(["ingest", str(good), "--out", str(out)]) == 0
    capsys.readouterr()
    digest = file_sha256(out)
    bad = csv_file(tmp_path, [HEADER] + rows(scale=90.0), name="bad.csv")
    fails(capsys, good, bad, "--out", out, "--force", names=bad, contains="degrees")
    assert file_sha256(out) == digest
    assert sorted(p.name for p in out.parent.iterdir()) == ["demos.h5"]  # no temporary left behind
    fails(capsys, good, "--out", out, names=out, contains="--force")
    assert file_sha256(out) == digest


def test_bad_options(tmp_path, capsys, out):
    good = csv_file(tmp_path, [HEADER] + rows(), name="good.csv")
    fails(capsys, good, "--out", out, "--object-size", "43,43,57", names="--object-size", contains="metres")
    fails(capsys, good, "--out", out, "--rate", "0", names="--rate")
    fails(capsys, good, "--out", tmp_path / "missing_dir" / "x.h5", names="missing_dir", contains="does not exist")
    side = tmp_path / "good.json"
    side.write_text("{not json")
    fails(capsys, good, "--out", out, names=side, contains="JSON")
    side.write_text(json.dumps({"object_size": [1, 2]}))
    fails(capsys, good, "--out", out, names=side, contains="object_size")


def test_folder_without_logs(tmp_path, capsys, out):
    folder = tmp_path / "notes"
    folder.mkdir()
    (folder / "readme.txt").write_text("nothing to ingest")
    fails(capsys, folder, "--out", out, names=folder, contains="no demonstration logs")


def test_bag_topic_of_another_type(tmp_path, capsys, out):
    path = write_bag(tmp_path / "b", [_demo()], ros=2, storage="sqlite3", topic="/joint_states")
    fails(capsys, path, "--out", out, "--topic", "/demo", names=path, contains="holds no sensor_msgs/msg/JointState")
