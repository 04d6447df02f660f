"""Writing a rig log in the canonical form, atomically (`write_log`)."""

import csv
import os
import tempfile
from decimal import Decimal
from pathlib import Path

import numpy as np

from data import sensors
from data.log_check import _first_problem, _where_in_memory
from data.log_format import _CANONICAL_EXP, LogError, RigLog


def write_log(path: str | os.PathLike, log: RigLog, *, stroke: float = sensors.STROKE_M) -> None:
    """Write a log in the canonical form, atomically.

    Layout: the metadata lines `# key: value`, then the header
    `t_s,z_m[,v_mps],p1_MPa,p2_MPa,u1_V,u2_V[,contact][,extra columns...]`, then one row per
    sample. `v_mps` is written only when `log.v` is not None: a log without a measured velocity
    gets no column rather than invented numbers. Floats are printed by their shortest exact
    decimal (`repr`), pressures shifted to MPa on the decimal text, so reading the file back gives
    the same float64 values bit for bit.

    The log is first checked as `read_log` would check the file (`check_log`), so the project
    never writes a log it would refuse to read. The file is written to a temporary file in the
    same folder and moved into place with `os.replace`: a failure leaves any previous file whole.

    Args:
        path: destination file.
        log: the log (SI units).
        stroke: the cylinder's stroke [m], for the position check.

    Raises:
        LogError: naming `path`, the row and the line it would be written on, if the log fails
            the checks; nothing is written then.
    """
    dest = Path(path)
    meta_lines = [f"# {k}: {v}" for k, v in log.meta.items()]
    problem = _first_problem(log, stroke, _CANONICAL_EXP)
    if problem is not None:
        if problem.meta_key is None:
            line_no = len(meta_lines) + 2 + problem.row
            where = f"{_where_in_memory(problem)} (line {line_no} as written)"
        else:
            where = _where_in_memory(problem)
        raise LogError(f"{dest}: {where}: {problem.reason}; nothing written")

    names: list[str] = []
    cols: list[list[str]] = []

    def add(name: str, cells: list[str]) -> None:
        names.append(name)
        cols.append(cells)

    add("t_s", _reprs(log.t))
    add("z_m", _reprs(log.z))
    if log.v is not None:
        add("v_mps", _reprs(log.v))
    add("p1_MPa", [_shift(s, -6) for s in _reprs(log.p1)])
    add("p2_MPa", [_shift(s, -6) for s in _reprs(log.p2)])
    add("u1_V", _reprs(log.u1))
    add("u2_V", _reprs(log.u2))
    if log.contact is not None:
        add("contact", [str(int(c)) for c in log.contact.tolist()])
    for name, a in log.extra.items():
        add(name, _reprs(a) if a.dtype == np.float64 else [str(x) for x in a.tolist()])

    dest_dir = dest.parent if str(dest.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest_dir)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            for line in meta_lines:
                f.write(line + "\n")
            writer = csv.writer(f, lineterminator="\n")
            writer.writerow(names)
            writer.writerows(zip(*cols, strict=True))
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file private (0600); give it the mode a plain open() would have had
        # (the umask read is process-wide, harmless for a file writer).
        os.chmod(tmp, dest.stat().st_mode & 0o7777 if dest.exists() else 0o666 & ~_umask())
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _reprs(a: np.ndarray) -> list[str]:
    return [repr(x) for x in a.tolist()]


def _shift(number: str, k: int) -> str:
    """The decimal text `number` times `10**k`, exactly (no binary rounding)."""
    return str(Decimal(number).scaleb(k).normalize()).replace("E", "e")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
