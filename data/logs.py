"""Rig logs (CSV): read, check and write them (CONTRACT.md, "Rig log (CSV)").

A rig log is plain CSV: optional metadata lines `# key: value` first, then one header row of
`quantity_unit` column names, then one row per controller period. Inside the project every
quantity is SI (s, m, m/s, Pa gauge, V); this module is the only place that converts.

Columns understood (any order; a name is split at its last underscore into quantity and unit):

| quantity | meaning | units accepted | required |
| --- | --- | --- | --- |
| `t` | time | `s`, `ms` | yes |
| `z` | piston position, 0 at the bottom stop | `m`, `mm` | yes |
| `p1`, `p2` | chamber pressures, gauge (PSE520 readings) | `MPa`, `kPa`, `Pa`, `bar` | yes |
| `u1`, `u2` | valve voltages as commanded | `V` | yes |
| `v` | piston velocity | `mps`, `mmps` | no |
| `contact` | touchdown switch, 0 or 1 | none: the column is named `contact` | no |

A column whose quantity is none of these (`F_N`, `z_d_m`, `mode`) is kept, as read, in
`RigLog.extra`: as float64 if every cell is a number, else as strings. A known quantity with a
unit not in the table (`p1_psi`, `t_us`, bare `t`, `contact_bool`) is refused, not guessed.

A log that cannot be used raises `LogError` with one line naming the file, the line and column,
and what is wrong (see `read_log`). Nothing is dropped, resampled or clipped.

Round trip: `write_log` prints every float by its shortest exact representation (Python's
`repr`), and unit scaling by powers of ten is done on the decimal text, not by a floating-point
multiplication, so `read_log(write_log(log))` reproduces every array bit for bit.
"""

from data.log_check import check_log
from data.log_format import (
    CANONICAL_COLUMNS,
    TIME_STEP_TOLERANCE,
    UNITS,
    LogError,
    RigLog,
    make_log,
)
from data.log_read import read_log
from data.log_write import write_log

__all__ = [
    "CANONICAL_COLUMNS",
    "TIME_STEP_TOLERANCE",
    "UNITS",
    "LogError",
    "RigLog",
    "check_log",
    "make_log",
    "read_log",
    "write_log",
]
