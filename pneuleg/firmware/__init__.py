"""Firmware export: the controller's constants in TI IQmath Q formats, the C header the firmware
(``firmware/pneuleg_ctrl.c``) includes, and a bit-exact emulation of its fixed-point arithmetic
for closed-loop co-simulation with the sensors' quantisation.

    spec   Q numbers, the constants and runtime formats (the Q rule), provenance
    files  the C header and its JSON twin
    fixed  the fixed-point controller (bit-exact with the C code) and its input conversion
    cosim  the firmware in the loop, the dead band, the valves' switching rate

Every name is importable from here (``from pneuleg import firmware; firmware.cosimulate``).
"""

from .cosim import (
    DEAD_BAND_FACTOR,
    CoSimulation,
    cosimulate,
    energy_resolution,
    measure,
    sensor_dead_band,
    switchings_per_s,
)
from .files import c_header, export_json
from .fixed import (
    FixedState,
    firmware_controller,
    fixed_controller,
    run_fixed_controller,
    to_q_input,
)
from .spec import (
    HEADER_NAME,
    JSON_NAME,
    Q_MAX,
    Q_MIN,
    QUANTITIES,
    Constant,
    FirmwareSpec,
    _shifts,  # noqa: F401  (the multiply shifts, for the tests of the formats)
    best_q,
    file_sha256,
    firmware_spec,
    input_ranges,
    provenance,
    q_range,
    quantity_bounds,
    read_gains_strict,
    to_iq,
)

__all__ = [
    "DEAD_BAND_FACTOR",
    "HEADER_NAME",
    "JSON_NAME",
    "Q_MAX",
    "Q_MIN",
    "QUANTITIES",
    "CoSimulation",
    "Constant",
    "FirmwareSpec",
    "FixedState",
    "best_q",
    "c_header",
    "cosimulate",
    "energy_resolution",
    "export_json",
    "file_sha256",
    "firmware_controller",
    "firmware_spec",
    "fixed_controller",
    "input_ranges",
    "measure",
    "provenance",
    "q_range",
    "quantity_bounds",
    "read_gains_strict",
    "run_fixed_controller",
    "sensor_dead_band",
    "switchings_per_s",
    "to_iq",
    "to_q_input",
]
