"""``docs/`` stays in step with the code: every parameter, scenario key and CLI option the docs
name exists, with the default they state, and every one the code has is documented."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from pneuleg.cli import build_parser
from pneuleg_jax import PAPER_SCENARIO, Params, Scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings if o.startswith("--")} - {"--help"}


def _key_table(text: str, heading: str) -> dict[str, str]:
    """``key -> default`` of the table under ``heading`` (rows ``| `key` | default | ...``)."""
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    return dict(re.findall(r"^\| `(\w+)` \| ([^|]+?) \|", section, flags=re.M))


def test_every_parameter_is_documented_with_its_default():
    table = _key_table((DOCS / "model.md").read_text(), "## Parameters")
    assert list(table) == list(Params._fields)
    for name, default in table.items():
        assert float(default) == getattr(Params(), name), name


def test_every_scenario_key_is_documented_with_its_default():
    table = _key_table((DOCS / "files.md").read_text(), "## Scenario file")
    assert list(table) == list(Scenario._fields)
    for name, default in table.items():
        assert float(default) == getattr(PAPER_SCENARIO, name), name


def test_every_option_named_in_the_docs_exists():
    known = set().union(*(_options(p) for p in _subparsers().values()))
    for page in DOCS.glob("*.md"):
        named = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", page.read_text()))
        assert named <= known, f"{page.name}: {sorted(named - known)} are no option"


@pytest.mark.parametrize("command", sorted(_subparsers()))
def test_every_option_of_every_command_is_documented_under_it(command):
    text = (DOCS / "commands.md").read_text()
    section = text.split(f"## `pneuleg {command}`", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", section))
    options = _options(_subparsers()[command])
    assert options <= named, f"undocumented: {sorted(options - named)}"
    assert named <= options, f"not options of {command}: {sorted(named - options)}"


def test_the_readme_links_the_docs():
    readme = (ROOT / "README.md").read_text()
    for page in DOCS.glob("*.md"):
        assert f"docs/{page.name}" in readme, page.name
    assert "../shared" not in readme  # the repository is self-contained


def test_the_tuning_api_is_documented_with_its_arguments():
    import inspect

    from tune import tune_gains

    section = (DOCS / "commands.md").read_text().split("### Tuning (`tune`)", 1)[1]
    named = set(re.findall(r"^\| `(\w+)`(?:, `(\w+)`)? \|", section, flags=re.M))
    documented = {n for pair in named for n in pair if n}
    keywords = set(inspect.signature(tune_gains).parameters) - {"params", "scenario", "weights"}
    assert documented == keywords
