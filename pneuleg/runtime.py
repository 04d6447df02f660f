"""What every command shares at run time: the exit statuses, the error a command raises when it
ran but could not deliver, the compilation cache and the CPU devices (set at a command's edge,
never in the library)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2
EXIT_FAILED = 3
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C


class CommandError(Exception):
    """A command that ran but could not deliver (e.g. a fit that did not converge)."""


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
