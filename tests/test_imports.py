"""The import graph runs one way (``python -m bench.imports``): the product tree, and planted
wrong arrows that the checker must catch."""

from __future__ import annotations

from pathlib import Path

from bench import imports


def test_product_tree_imports_run_one_way_without_cycles():
    problems, edges = imports.check()
    assert problems == []
    assert ("pneuleg", "pneuleg_jax") in edges  # the graph was actually read
    assert not any(imports.LAYERS[a] <= imports.LAYERS[b] for a, b in edges)


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        f = tmp_path / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    for pkg in ("pneuleg_jax", "data", "identify", "tune", "pneuleg"):
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


def test_checker_catches_upward_sideways_dynamic_and_cycles(tmp_path):
    root = _tree(
        tmp_path,
        {
            "pneuleg_jax/plant.py": "def f():\n    from pneuleg.cli import main\n",  # late, upward
            "data/logs.py": "import data.io\n",
            "data/io.py": "from data import logs\n",  # a cycle inside a layer
            "tune/a.py": "from identify import fit\n",  # sideways
            "identify/fit.py": "import importlib\nimportlib.import_module('tune')\n",
            "pneuleg/cli.py": "from pneuleg_jax import plant\n",  # fine: downward
        },
    )
    problems, _ = imports.check(root)
    text = "\n".join(problems)
    assert "pneuleg_jax/plant.py:2: imports pneuleg.cli (up" in text
    assert "tune/a.py:1: imports identify.fit (sideways" in text
    assert "identify/fit.py:2: importlib.import_module" in text
    assert "import cycle: data.io -> data.logs" in text
    assert "import cycle: pneuleg.cli -> pneuleg_jax.plant" in text  # the upward arrow closes one
    assert not any(p.startswith("pneuleg/cli.py") for p in problems)
    assert len(problems) == 5
