"""README.md's figures tables are what ``bench/*.json`` give (``python -m bench.readme_tables``)."""

from __future__ import annotations

import pytest

from bench import readme_tables


def test_readme_tables_are_up_to_date_with_the_measurements():
    assert readme_tables.main(["--check"]) == 0, "run: python -m bench.readme_tables"


def test_a_stale_table_is_found_and_rewritten(tmp_path, monkeypatch):
    text = readme_tables.README.read_text()
    stale = text.replace("| single | JAX jit | ", "| single | JAX jit | 1 ms | ", 1)
    assert stale != text
    path = tmp_path / "README.md"
    path.write_text(stale)
    assert readme_tables.main(["--check", "--readme", str(path)]) == 1
    assert readme_tables.main(["--readme", str(path)]) == 0
    assert path.read_text() == text
    monkeypatch.setitem(readme_tables.TABLES, "unmarked", lambda: "")
    with pytest.raises(ValueError, match="no markers for the table"):
        readme_tables.render(text)
