"""The ``pneuleg`` console script (CONTRACT.md's commands).

Exit status: 0 done; 2 bad argument or file (a one-line message, no traceback); 3 the work ran
but failed its own checks (a fit or a tuning that did not converge), with the reason printed.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

EXIT_BAD_INPUT = 2
EXIT_FAILED = 3

# Command name -> module with ``add_arguments(parser)`` and ``run(args) -> int``.
COMMANDS = {
    "simulate": "pneuleg_jax.commands.simulate",
    "identify": "identify.cli",
    "tune": "tune.cli",
    "montecarlo": "pneuleg_jax.commands.montecarlo",
    "export": "pneuleg_jax.commands.export",
    "demo": "pneuleg_jax.commands.demo",
}


class CommandError(Exception):
    """A command that ran but could not deliver (e.g. a fit that did not converge)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2 (CONTRACT.md)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pneuleg", description="pneumatic leg: simulate, identify, tune, export")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # a command whose module is not part of this build is not offered
        cmd = sub.add_parser(name, help=(module.__doc__ or name).splitlines()[0])
        module.add_arguments(cmd)
        cmd.set_defaults(_module=module)
    return parser


CACHE_DIR = Path("~/.cache/pneuleg/jax")
"""Default persistent compilation cache (``--cache-dir``)."""


def add_cache_dir(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--cache-dir",
        default=str(CACHE_DIR),
        metavar="DIR",
        help=f"persistent XLA compilation cache ('' for none; default {CACHE_DIR})",
    )


def use_compilation_cache(path: str) -> None:
    """Keep compiled programs in ``path`` across runs (JAX's persistent cache): a repeat run of
    the same problem sizes skips its compiles. Set at a command's edge, never in the library. A
    folder that cannot be made is reported and the run goes on without the cache."""
    import jax

    if not path:
        return
    folder = Path(path).expanduser()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        sys.stderr.write(f"pneuleg: no compilation cache ({folder}: {exc.strerror})\n")
        return
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def use_every_core() -> None:
    """One JAX CPU device per core this process may run on, so that sharded work (the
    identification's segments, a Monte Carlo study's samples) runs on all of them; unsharded
    work runs on the first, as with one. Only before JAX starts its backends; a device count
    the user chose (``JAX_NUM_CPU_DEVICES``, or ``--xla_force_host_platform_device_count`` in
    ``XLA_FLAGS``) wins."""
    import jax

    if "JAX_NUM_CPU_DEVICES" in os.environ or "host_platform_device_count" in os.environ.get(
        "XLA_FLAGS", ""
    ):
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    jax.config.update("jax_num_cpu_devices", max(1, cores or 1))


def entry() -> int:
    """The console script: :func:`main` with one CPU device per core (:func:`use_every_core`;
    ``main`` itself leaves the devices to its caller, as the tests that call it in-process)."""
    use_every_core()
    return main()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    import jax

    # The application edge chooses float64 for the whole run (the library never does).
    jax.config.update("jax_enable_x64", True)
    args = build_parser().parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except (ValueError, OSError) as exc:
        sys.stderr.write(f"pneuleg {args.command}: error: {_one_line(exc)}\n")
        return EXIT_BAD_INPUT
    except CommandError as exc:
        sys.stderr.write(f"pneuleg {args.command}: failed: {_one_line(exc)}\n")
        return EXIT_FAILED


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename:
        text = f"{exc.filename}: {exc.strerror}"
    return " ".join(text.split())


if __name__ == "__main__":
    raise SystemExit(entry())
