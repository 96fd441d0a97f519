"""scripts/bench.py end to end on a tiny clip: it runs and writes the figures it promises (no timing asserted)."""
from __future__ import annotations

import json

import pytest

from torchtrack.cli import bench


def test_bench_writes_its_json(tmp_path):
    out = tmp_path / "bench.json"
    rc = bench.main(["--batches", "1", "2", "--frames", "3", "--size", "96", "72", "--scenario", "demo",
                     "--no-compile", "--no-golden", "--repeats", "1", "--cache", str(tmp_path / "cache"),
                     "--json", str(out)])
    assert rc == 0
    got = json.loads(out.read_text())
    assert set(got["fps"]) == {"1", "2"} and all(got["fps"][b]["eager"] > 0 for b in ("1", "2"))
    assert got["golden_fps"] is None and got["ratio_golden"] is None
    assert got["stage_shares"].keys() == set(bench.STAGES)
    assert sum(got["stage_shares"].values()) == pytest.approx(1.0)
    assert got["peak_rss_gib"] > 0


def test_bench_rejects_a_short_clip(capsys):
    assert bench.main(["--frames", "2", "--no-golden"]) == 2
    assert "at least 3" in capsys.readouterr().err
