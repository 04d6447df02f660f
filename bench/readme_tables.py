"""The README's figures tables, rendered from the measurements in ``bench/*.json``.

    .venv/bin/python -m bench.readme_tables          # rewrite the tables in README.md
    .venv/bin/python -m bench.readme_tables --check  # exit 1, naming the stale tables

Each table sits in README.md between ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``; what
lies between is replaced by :data:`TABLES`'s rendering of the json files, so prose and
measurement cannot disagree (``tests/test_readme_tables.py`` runs the check in ``make test``).
A benchmark that writes new json is followed by this command.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).resolve().parent
README = HERE.parent / "README.md"


def _load(name: str) -> dict:
    return json.loads((HERE / name).read_text())


def _ms(x_ms: float) -> str:
    return f"{x_ms:.3g} ms"


def core() -> str:
    """``bench/core_results.json`` (``python -m bench.core_bench``), and where the same rollout
    is timed by ``bench.compare``, why its time differs."""
    r = _load("core_results.json")
    single = next(row for row in _load("results.json")["summary"]["table"]
                  if row["task"] == "single" and row["contender"] == "JAX jit")  # fmt: skip
    rows = [
        ("one 1 s closed-loop rollout of the paper's scenario", _ms(r["closed_loop_1s_ms"]),
         "< 5 ms"),
        ("the 3 s open-loop hard case (tests' accuracy)", _ms(r["open_loop_hard_3s_ms"]),
         "< 50 ms"),
        ("compile time of the closed-loop rollout", f"{r['compile_closed_loop_s']:.2g} s", "< 5 s"),
        ("`value_and_grad` of a trajectory loss / the forward loss",
         f"{r['value_and_grad_over_forward']:.2g}x", "< 3x"),
    ]  # fmt: skip
    lines = ["| measure | median | aim |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    why = (
        f"The same rollout takes {_ms(single['median_s'] * 1e3)} in the comparison below"
        " (`bench/results.json`): there only Fs Fc Bv tau_v Cd are arguments of the compiled"
        " function and XLA folds the other parameters in as constants; here every parameter,"
        " gain and set point is an argument (`bench/core_results.json`)."
    )
    return "\n".join([*lines, "", textwrap.fill(why, width=96)])


def _compare_table(header: str) -> str:
    """The table of ``bench/RESULTS.md`` (``bench.compare.report.markdown`` of
    ``bench/results.json``) whose header row starts with ``header``."""
    from bench.compare.report import markdown

    lines = markdown(_load("results.json")).splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith(header))
    end = start
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    return "\n".join(lines[start:end])


def compare() -> str:
    """The contenders' timings (``bench/results.json``, ``python -m bench.compare``)."""
    return _compare_table("| task | contender |")


def compare_goals() -> str:
    """The issue-7 goals against the timings (``bench/results.json``)."""
    return _compare_table("| goal (issue 7) |")


TABLES: dict[str, Callable[[], str]] = {
    "core": core,
    "compare": compare,
    "compare_goals": compare_goals,
}


def render(text: str) -> tuple[str, list[str]]:
    """``text`` with every marked table re-rendered, and the names of those that changed.
    A marker without its table function, or a table without its markers, is an error."""
    changed = []
    found = set()

    def sub(m: re.Match) -> str:
        name = m.group(1)
        if name not in TABLES:
            raise ValueError(f"README.md: table marker {name!r} has no renderer in {__name__}")
        found.add(name)
        new = TABLES[name]()
        if m.group(2).strip("\n") != new:
            changed.append(name)
        return f"<!-- table:{name} -->\n{new}\n<!-- /table:{name} -->"

    out = re.sub(r"<!-- table:(\w+) -->\n(.*?)<!-- /table:\1 -->", sub, text, flags=re.S)
    missing = sorted(set(TABLES) - found)
    if missing:
        raise ValueError(f"README.md: no markers for the table(s) {', '.join(missing)}")
    return out, changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only say whether README.md is stale")
    ap.add_argument("--readme", type=Path, default=README, help="the README (README.md)")
    args = ap.parse_args(argv)
    text = args.readme.read_text()
    out, changed = render(text)
    if args.check:
        if changed:
            print(
                f"{args.readme}: stale table(s) {', '.join(changed)}; run python -m"
                " bench.readme_tables",
                file=sys.stderr,
            )
            return 1
        return 0
    if out != text:
        args.readme.write_text(out)
    print(f"{args.readme}: {len(TABLES)} tables, {len(changed)} rewritten", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
