"""Hardening (issue 16), outputs of io: tables written atomically, whole trees through a temporary folder.

A failed write leaves the previous file (or none) and no temporary file; a tree is written into a temporary
folder beside its destination and moved into place at the end, so that a failed conversion leaves nothing
(the issue found 88 files left by ``dataset convert`` and 2015 by ``simulate``).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io import ZhangDataset
from uwbswarm.io.outputs import check_folder_output, check_stream_output, write_folder
from uwbswarm.io.tables import write_table
from uwbswarm.io.zhang.convert import convert_dataset


def _frame() -> pd.DataFrame:
    return pd.DataFrame({"t": [0.0, 1.0], "x": [1.0, 2.0]})


def test_write_table_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "t.csv"
    target.write_text("previous\n")

    def half(self: pd.DataFrame, path: Path, **_: object) -> None:
        Path(path).write_text("half a ta")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pd.DataFrame, "to_csv", half)
    with pytest.raises(ConfigError, match=r"t\.csv: cannot write: No space left on device"):
        write_table(_frame(), target)
    assert target.read_text() == "previous\n"
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


@pytest.mark.parametrize("case", ["parent-is-a-file", "is-a-folder"])
def test_write_table_checks_the_path_first(tmp_path: Path, case: str) -> None:
    (tmp_path / "f").write_text("x")
    (tmp_path / "d.csv").mkdir()
    target = tmp_path / "f" / "t.csv" if case == "parent-is-a-file" else tmp_path / "d.csv"
    with pytest.raises(ConfigError, match=r"is not a folder|is a folder"):
        write_table(_frame(), target)


def _tree(files: dict[str, str]):  # type: ignore[no-untyped-def]
    def write(tmp: Path) -> list[Path]:
        out = []
        for rel, text in files.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_text(text)
            out.append(tmp / rel)
        return out

    return write


def test_write_folder_renames_a_new_tree_into_place(tmp_path: Path) -> None:
    target = tmp_path / "out"
    written = write_folder(target, _tree({"a/x.csv": "1", "b.csv": "2"}))
    assert written == (target / "a" / "x.csv", target / "b.csv")
    assert (target / "a" / "x.csv").read_text() == "1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporary folder left


def test_write_folder_replaces_its_entries_and_keeps_the_others(tmp_path: Path) -> None:
    target = tmp_path / "out"
    write_folder(target, _tree({"a/old.csv": "old", "keep.txt": "mine"}))
    write_folder(target, _tree({"a/x.csv": "new"}))
    assert sorted(p.name for p in (target / "a").iterdir()) == ["x.csv"]  # the folder is swapped whole
    assert (target / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_failed_tree_leaves_nothing(tmp_path: Path) -> None:
    def failing(tmp: Path) -> list[Path]:
        (tmp / "half.csv").write_text("half")
        raise DatasetError("simulated failure halfway")

    with pytest.raises(DatasetError, match="halfway"):
        write_folder(tmp_path / "out", failing)
    assert list(tmp_path.iterdir()) == []


def test_a_file_where_the_tree_puts_a_folder_is_refused_before_anything_moves(tmp_path: Path) -> None:
    target = tmp_path / "out"
    target.mkdir()
    (target / "a").write_text("a file")
    with pytest.raises(ConfigError, match=r"out/a: exists and is a file; the output puts a folder there"):
        write_folder(target, _tree({"b.csv": "2", "a/x.csv": "1"}))
    assert sorted(p.name for p in target.iterdir()) == ["a"] and (target / "a").read_text() == "a file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_check_folder_output(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        check_folder_output(tmp_path / "f")
    with pytest.raises(ConfigError, match=r"parent .* is not a folder"):
        check_folder_output(tmp_path / "f" / "sub")
    assert check_folder_output(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"


def test_convert_with_a_file_where_a_flight_folder_goes(tmp_path: Path, synthetic: ZhangDataset) -> None:
    out = tmp_path / "tidy"
    out.mkdir()
    (out / "Flying_straight").write_text("not a folder")
    with pytest.raises(ConfigError, match="Flying_straight: exists and is a file; the output puts a folder"):
        convert_dataset(synthetic, out)
    assert [p.name for p in out.iterdir()] == ["Flying_straight"]  # nothing written, nothing left
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tidy"]


def test_convert_that_fails_halfway_leaves_nothing(
    tmp_path: Path, synthetic: ZhangDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    import uwbswarm.io.zhang.convert as convert

    calls = []

    def failing_tum(*args: object, **kwargs: object) -> list[Path]:
        calls.append(1)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(convert, "write_tum_tags", failing_tum)
    with pytest.raises(ConfigError, match="tidy: cannot write: No space left on device"):
        convert_dataset(synthetic, tmp_path / "tidy")
    assert calls and list(tmp_path.iterdir()) == []


def test_a_stream_output_is_never_truncated(tmp_path: Path) -> None:
    old = tmp_path / "fixes.ndjson"
    old.write_text("{}\n")
    with pytest.raises(
        ConfigError, match=r"-o fixes file .*fixes\.ndjson already holds 3 bytes; it is never"
    ):
        check_stream_output(old, what="-o fixes file")
    assert check_stream_output(old, append=True) == old and old.read_text() == "{}\n"
    (tmp_path / "empty.bin").touch()
    assert check_stream_output(tmp_path / "empty.bin") == tmp_path / "empty.bin"  # nothing to lose
    with pytest.raises(ConfigError, match="is a directory"):
        check_stream_output(tmp_path)
