"""The committed results tables are what their generators make of the committed reports."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paper_table_md_is_regenerated_from_the_committed_reports(tmp_path, monkeypatch):
    """benchmarks/results/paper_table.md is never edited by hand: rebuilding it from the
    reports' JSON gives the committed file, both parts, each labelled with its task."""
    paper_table = _load("paper_table")
    monkeypatch.setattr(paper_table, "OUT", tmp_path / "paper_table.md")
    paper_table.main()
    text = (tmp_path / "paper_table.md").read_text()
    assert text == (ROOT / "benchmarks" / "results" / "paper_table.md").read_text()
    first, second = text.index("## The paper's task"), text.index("## Our task, beyond")
    assert first < second
    assert "examples/sweeps/paper_table.yaml" in text[second:]
