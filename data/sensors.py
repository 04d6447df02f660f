"""What the rig's sensors and actuators can produce: ranges, resolutions, noise.

One constant per fact, each with its unit and its source. The log reader (`data.logs`) refuses
values outside these ranges, so a change here changes which logs are accepted.

The rig (paper, section 4, Fig. 8): FESTO DNCI-50-250-P-A-S2 cylinder, two SMC PSE520-01 pressure
sensors, two FESTO MPYE-5-1/4-010-B proportional valves, a TI TMS320F2812 DSP with integrated
AD converters, an OMRON E2K-X8ME1 touchdown switch.

Where a datasheet could not be consulted the value is marked ASSUMPTION, with the reasoning.
"""

import jax.numpy as jnp

from pneuleg_jax.constants import P_ATM as P_ATM  # Pa; the gauge/absolute offset of MODEL.md
from pneuleg_jax.constants import U_MAX, U_MIN
from pneuleg_jax.loop import Sensor

# --- cylinder ---------------------------------------------------------------------------------
STROKE_M = 0.25  # m; DNCI-50-250: 250 mm stroke (MODEL.md parameter `s`)

# --- pressure sensors (SMC PSE520-01), gauge ------------------------------------------------
# ASSUMPTION: no PSE520 datasheet was found. The figures are those of its PSE5xx sibling for
# positive pressure, the PSE530 (rated 0 to 1 MPa gauge, 1..5 V analog output, accuracy
# +-2 % F.S., repeatability +-0.2 % F.S.). A 0..1 MPa range is the one that covers the rig's
# 0.52 MPa gauge supply (MODEL.md `ps`) with margin; SMC's next range down (0..100 kPa family) would
# saturate at a tenth of the supply.
PSE520_RATED_MIN_PA = 0.0  # Pa gauge; lower end of the rated range (ASSUMPTION, see above)
PSE520_RATED_MAX_PA = 1.0e6  # Pa gauge; upper end of the rated range (ASSUMPTION, see above)
PSE520_SPAN_PA = PSE520_RATED_MAX_PA - PSE520_RATED_MIN_PA  # Pa; full scale (F.S.)
PSE520_ACCURACY_PA = 0.02 * PSE520_SPAN_PA  # Pa; +-2 % F.S. (ASSUMPTION, PSE530 figure)
PSE520_REPEATABILITY_PA = 0.002 * PSE520_SPAN_PA  # Pa; +-0.2 % F.S. (ASSUMPTION, PSE530 figure)
# Typical sample-to-sample noise [Pa, 1 sigma]: taken as the repeatability. The paper's rig
# reports pressure errors <= 0.002 MPa (section 4), consistent with this.
PSE520_NOISE_PA = PSE520_REPEATABILITY_PA

# Range a logged gauge pressure must lie in to be accepted [Pa]. Above: the rated maximum plus the
# accuracy band (a sensor reading past that is saturated or the column is in another unit). Below:
# absolute vacuum; a piezoresistive gauge sensor's output continues below its rated zero (the
# PSE530's 1..5 V output gives 0.6 V at -0.1 MPa), and a chamber expanding faster than it fills can
# sit below atmosphere, so only a reading below -P_ATM is impossible.
PRESSURE_LOG_MIN_PA = -P_ATM  # Pa gauge
PRESSURE_LOG_MAX_PA = PSE520_RATED_MAX_PA + PSE520_ACCURACY_PA  # Pa gauge

# --- AD conversion (TMS320F2812) --------------------------------------------------------------
ADC_BITS = 12  # bits; TMS320F2812 datasheet: 12-bit ADC
ADC_FULL_SCALE_V = 3.0  # V; TMS320F2812 datasheet: ADC input range 0..3 V
# ASSUMPTION: the signal conditioning maps the sensor's rated span onto the ADC's full scale, so one
# code is this many Pa (about 244 Pa, far below the sensor's own repeatability).
PRESSURE_LSB_PA = PSE520_SPAN_PA / 2**ADC_BITS  # Pa per ADC code

# --- position encoder (integrated in the DNCI cylinder) ---------------------------------------
# ASSUMPTION: the DNCI's incremental displacement encoder as read by the DSP resolves 0.01 mm; no
# datasheet figure was checked. Only the tolerance below depends on it.
ENCODER_RESOLUTION_M = 1.0e-5  # m per count (ASSUMPTION)
# A logged position may lie this far outside [0, stroke] [m]: ten counts, for a zero-reference
# offset of a few counts at either stop. Anything further is not the piston.
POSITION_TOLERANCE_M = 10 * ENCODER_RESOLUTION_M

# --- valves (FESTO MPYE-5-1/4-010-B) ------------------------------------------------------------
U_MIN_V = U_MIN  # V; set-point range 0..10 V ("-010-" in the type code; paper eq. 7)
U_MAX_V = U_MAX  # V; as above
# A commanded voltage may pass the range by this much [V]: round-off in whatever computed and
# printed it, nothing more; the firmware limits its outputs to 0..10 V.
VOLTAGE_TOLERANCE_V = 1.0e-9


def quantise(z, p1, p2):
    """What the DSP reads: ``z`` [m] on the encoder's grid, the gauge pressures [Pa] through the
    12-bit converter over the PSE520's rated span. Both are ideal quantisers (round to the
    nearest code, ASSUMPTION: no offset or gain error; add any sensor noise to ``p1 p2`` before);
    the converter's codes saturate at 0 and 4095. Used by the log generator and by the
    firmware's co-simulation alike."""
    top = 2**ADC_BITS - 1

    def adc(p):
        code = jnp.clip(jnp.round((p - PSE520_RATED_MIN_PA) / PRESSURE_LSB_PA), 0, top)
        return PSE520_RATED_MIN_PA + code * PRESSURE_LSB_PA

    return jnp.round(z / ENCODER_RESOLUTION_M) * ENCODER_RESOLUTION_M, adc(p1), adc(p2)


def _read_dsp(s, observed, noise):
    z, p1, p2 = observed
    if noise is not None:
        p1, p2 = p1 + noise[0], p2 + noise[1]
    return quantise(z, p1, p2), s


DSP = Sensor(init=lambda: (), read=_read_dsp)
"""The DSP's sensors as the closed loop (:func:`pneuleg_jax.loop.run`) reads them:
:func:`quantise` of the rig's ``(z, p1, p2)`` (gauge), with the loop's per-sample input, where
there is one, the pressure sensors' noise ``(2,)`` [Pa] added before the converter."""
