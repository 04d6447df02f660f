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
"""Default persistent compilation cache (``--cache-dir``), unless ``PNEULEG_CACHE_DIR`` names
another (the test suite's own, so that it neither reads nor fills the user's)."""
CACHE_ENV = "PNEULEG_CACHE_DIR"


def add_cache_dir(parser: argparse.ArgumentParser) -> None:
    default = os.environ.get(CACHE_ENV, str(CACHE_DIR))
    parser.add_argument(
        "--cache-dir",
        default=default,
        metavar="DIR",
        help=f"persistent XLA compilation cache ('' for none; default {default}, from"
        f" ${CACHE_ENV} when set)",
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


WIDE_VECTORS = "--xla_cpu_prefer_vector_width=512"
"""XLA:CPU's choice of 512-bit vectors. XLA prefers 256 bits on x86 (where 512-bit code used to
slow Intel cores' clocks); on a core with AVX-512 the wider code runs the batched rollouts
faster with the same results bit for bit (elementwise code: the width changes no rounding).
Measured: ``python -m bench.montecarlo_bench --widths 256,512``, docs/throughput.md."""


def cpu_has_avx512(cpuinfo: str | None = None) -> bool:
    """Whether this machine's cores have AVX-512 (``avx512f`` in /proc/cpuinfo's flags; False
    where it cannot be read)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            return "avx512f" in value.split()
    return False


def use_wide_vectors(cpuinfo: str | None = None) -> bool:
    """Ask XLA:CPU for 512-bit vector code (:data:`WIDE_VECTORS`) where the cores have AVX-512,
    through ``XLA_FLAGS`` (read when JAX starts its backends, and inherited by the worker
    processes of a local multi-process run). A vector width the user chose in ``XLA_FLAGS``
    wins. Returns whether it was set. Only at a command's edge, never in the library."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_prefer_vector_width" in flags or not cpu_has_avx512(cpuinfo):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {WIDE_VECTORS}".strip()
    return True


# --------------------------------------------------------------------------------------------
# Several processes (jax.distributed), set up at a command's edge


def add_processes(parser: argparse.ArgumentParser) -> None:
    """``--processes N`` (N local processes on this machine) and, for processes on several
    hosts, ``--coordinator HOST:PORT --num-processes N --process-id K``."""
    group = parser.add_argument_group("several processes (jax.distributed)")
    group.add_argument(
        "--processes",
        type=int,
        default=1,
        metavar="N",
        help="run over N local processes (1: this one only); their cores share the work",
    )
    group.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="address of process 0's coordinator service: run the same command on every host"
        " with --num-processes and its own --process-id",
    )
    group.add_argument("--num-processes", type=int, metavar="N", help="processes in all")
    group.add_argument("--process-id", type=int, metavar="K", help="this process: 0..N-1")


def check_processes(args: argparse.Namespace) -> None:
    """Refuse inconsistent process options with a one-line ``ValueError``."""
    if args.processes < 1:
        raise ValueError(f"--processes {args.processes}: must be >= 1")
    given = [x is not None for x in (args.coordinator, args.num_processes, args.process_id)]
    if any(given) and not all(given):
        raise ValueError("--coordinator, --num-processes and --process-id go together")
    if all(given):
        if args.processes != 1:
            raise ValueError("--processes: not with --coordinator (one process per launch)")
        if args.num_processes < 1:
            raise ValueError(f"--num-processes {args.num_processes}: must be >= 1")
        if not 0 <= args.process_id < args.num_processes:
            raise ValueError(
                f"--process-id {args.process_id}: must be in 0..{args.num_processes - 1}"
            )
        host, _, port = args.coordinator.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--coordinator {args.coordinator}: expected HOST:PORT")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on ``host`` now (for a local coordinator)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def local_cores() -> int:
    """Cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def start_distributed(
    coordinator: str,
    num_processes: int,
    process_id: int,
    cpu_devices: int | None = None,
    timeout_s: int = 120,
) -> None:
    """Join ``jax.distributed`` as ``process_id`` of ``num_processes`` (process 0 hosts the
    coordinator at ``coordinator``), with CPU collectives over gloo; ``cpu_devices`` sets this
    process's CPU device count (default: as configured). Only before JAX starts its backends;
    afterwards ``jax.devices()`` lists every process's devices."""
    import jax

    if cpu_devices is not None:
        jax.config.update("jax_num_cpu_devices", cpu_devices)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator,
        num_processes,
        process_id,
        initialization_timeout=timeout_s,
        heartbeat_timeout_seconds=max(10, timeout_s // 4),
        shutdown_timeout_seconds=2 * timeout_s,
    )


def end_distributed(procs: list) -> list[int]:
    """Process 0 of a local run, its results written: leave ``jax.distributed`` (a barrier the
    workers wait at on their way out), then wait for the workers; their exit statuses."""
    import jax

    jax.distributed.shutdown()
    return stop_workers(procs)


def spawn_workers(argv: list[str], coordinator: str, num_processes: int, cpu_devices: int) -> list:
    """Start processes 1..N-1 of a local ``jax.distributed`` run: ``python -m pneuleg.cli``
    with ``argv`` plus the coordinator options, each with ``cpu_devices`` CPU devices, in this
    working directory; their output goes to this process's stderr. Returns the ``Popen``s."""
    import subprocess

    env = dict(os.environ)
    env["JAX_NUM_CPU_DEVICES"] = str(cpu_devices)
    procs = []
    for k in range(1, num_processes):
        cmd = [sys.executable, "-m", "pneuleg.cli", *argv]
        cmd += ["--coordinator", coordinator, "--num-processes", str(num_processes)]
        cmd += ["--process-id", str(k)]
        procs.append(subprocess.Popen(cmd, env=env, stdout=sys.__stderr__, stderr=sys.__stderr__))
    return procs


def stop_workers(procs: list, timeout_s: float = 60.0) -> list[int]:
    """Wait up to ``timeout_s`` for the worker processes, then terminate those still running
    (``timeout_s = 0``: at once, e.g. when process 0 fails); returns their exit statuses."""
    import subprocess

    codes = []
    for proc in procs:
        try:
            codes.append(proc.wait(timeout=timeout_s) if timeout_s > 0 else proc.poll())
        except subprocess.TimeoutExpired:
            codes.append(None)
        if codes[-1] is None:
            proc.terminate()
            codes[-1] = proc.wait()
    return codes
