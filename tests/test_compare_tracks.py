"""scripts/compare_tracks.py: bit-for-bit comparison of two batch_track output folders."""
import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compare_tracks.py"
spec = importlib.util.spec_from_file_location("compare_tracks", SCRIPT)
compare_tracks = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compare_tracks)

ROWS = "frame,target,slot,tx\n1,1,0,0.12345679\n2,1,0,0.23456789\n"


def _out(root: Path, **seqs: str) -> Path:
    for name, text in seqs.items():
        (root / name).mkdir(parents=True)
        (root / name / "tracks.csv").write_text(text)
    return root


def test_identical_folders(tmp_path, capsys):
    a = _out(tmp_path / "a", s1=ROWS, s2=ROWS)
    b = _out(tmp_path / "b", s1=ROWS, s2=ROWS)
    assert compare_tracks.main([str(a), str(b)]) == 0
    assert "s1: identical (2 rows)" in capsys.readouterr().out


def test_one_digit_differs(tmp_path, capsys):
    a = _out(tmp_path / "a", s1=ROWS)
    b = _out(tmp_path / "b", s1=ROWS.replace("0.23456789", "0.23456788"))   # the last float32 digit
    assert compare_tracks.main([str(a), str(b)]) == 1
    out = capsys.readouterr().out
    assert "s1: line 3 differs" in out and "0.23456788" in out


@pytest.mark.parametrize("b_rows", [{"s1": ROWS + "3,1,0,0.5\n"}, {}])
def test_a_row_or_a_sequence_missing(tmp_path, capsys, b_rows):
    a = _out(tmp_path / "a", s1=ROWS, s2=ROWS)
    b = _out(tmp_path / "b", s2=ROWS, **b_rows)
    assert compare_tracks.main([str(a), str(b)]) == 1


def test_bad_arguments(tmp_path, capsys):
    assert compare_tracks.main([str(tmp_path / "nope"), str(tmp_path)]) == 2
    (tmp_path / "empty").mkdir()
    assert compare_tracks.main([str(tmp_path / "empty"), str(tmp_path)]) == 2
    assert "no <sequence>/tracks.csv" in capsys.readouterr().err
