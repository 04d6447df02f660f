"""A lower bound on the worst-case final position error of the robust problem.

Derivation. Near the end of an upward move the valves are almost closed (``u ~ u0``), so the
chambers act as closed adiabatic springs: ``p_i V_i^k = const`` gives, with absolute pressures,
``dp1/dz = k p1 A / V1`` and ``dp2/dz = -k p2 A / V2``, and the applied force
``F_app = (p2 - p1) A - m g`` falls with ``z`` at the rate

    K = -dF_app/dz = k A^2 (p1 / V1 + p2 / V2)          [N/m]   (pneumatic stiffness)

evaluated at the set pressures and the target (``V1 = A (s - z_d + z10)``, ``V2 = A (z_d + z20)``).
A piston sliding up slowly comes to rest where ``F_app`` has fallen to the Coulomb friction
``F_c`` (``B_v v -> 0``), and stays there while ``|F_app| <= F_s``. The gains and offsets
``dE1 dE2`` are the same for every rig, so they fix the force profile the piston meets; a
sample's friction then shifts its rest point by ``-dF_c / K``. Across the box ``F_c (1 +- X)``
the rest points span

    dz = 2 X F_c / K.

No sample may pass ``z_d``, so the lowest-friction corner can at best rest at ``z_d`` and the
highest-friction corner rests at least ``dz`` below: ``max |e_z| >= 2 X F_c / K``. The supply
pressure and ``B_v`` change the transient, not the rest point, and do not enter. The bound can be
beaten only by changing ``K``: raising both set pressures (through ``dE``) stiffens the piston at
the price of a pressure error, ``dz' = 2 X F_c / K(p1', p2')``.

Which stiffness binds. The closed-chamber ``K`` holds only while the valves stay shut. The
energy-PD law has no integral action but drives ``E_i`` to ``E_id + dE_i`` whatever the gains
(a steady state needs ``u_i = u_0``, i.e. a zero energy error); once the energies reach their
targets with the piston held, ``p_i V_i`` (gauge) is fixed and the force falls with ``z`` at

    K_E = A^2 (p1g / V1 + p2g / V2)                     [N/m]   (stiffness at fixed energies)

(gauge pressures, no ``k``: about half of ``K`` at the paper's set points). A piston that creeps
on while the energies settle meets ``K_E``, and at the end of a horizon long enough to settle
every sample that is the stiffness the rest points spread by:

    dz_E = 2 X F_c / K_E.

Measured (paper's scenario, 0.4 s, spread 0.2): the paper's gains put 1000 random plants' rest
points between -0.234 and +0.235 mm, a span of 0.469 mm = ``dz_E`` (0.4694 mm), not ``dz``
(0.252 mm). So ``dz_E`` is the bound a settled design meets; ``dz`` would need the valves shut
before the energies settle. The robust tuner (N = 64 with the box's corners, shared gains) ends
at 0.4708 mm on its samples (1.003 ``dz_E``) with 0.93 kPa pressure error.

Neither is a theorem: a piston that stops early (inertia, static friction ``F_s > F_c``) may
rest anywhere ``|F_app| <= F_s`` holds; the bound is that of a slow approach, which is how the
no-overshoot constraint makes the piston arrive. (Measured: one of 1000 fresh plants, Fc +1.5 %,
Fs +12 %, Bv -20 %, ps +19 %, stops early under those gains and rests 0.620 mm short; the SciPy
reference agrees, 0.625 mm.)
"""

from __future__ import annotations

from pneuleg_jax import Params, Scenario, chamber
from pneuleg_jax.constants import P_ATM


def _spring(p: Params, sc: Scenario, p1, p2) -> float:
    """``A^2 (p1/V1 + p2/V2)`` [N/m] at ``z_d``: the force slope of two chambers whose ``p_i V_i``
    are held, for the pressures ``p1 p2`` [Pa] in whichever reference the products are held."""
    V1, V2 = chamber.volumes(sc.zd, p)
    return float(p.A**2 * (p1 / V1 + p2 / V2))


def pneumatic_stiffness(p: Params, sc: Scenario, p1d=None, p2d=None) -> float:
    """``K = k A^2 (p1/V1 + p2/V2)`` [N/m] at ``z_d`` and the set pressures (absolute inside):
    closed adiabatic chambers hold ``p_i V_i^k``, ``k`` times the slope at fixed ``p_i V_i``."""
    p1 = (sc.p1d if p1d is None else p1d) + P_ATM
    p2 = (sc.p2d if p2d is None else p2d) + P_ATM
    return float(p.k) * _spring(p, sc, p1, p2)


def energy_stiffness(p: Params, sc: Scenario, absolute: bool = False) -> float:
    """``K_E = A^2 (p1g/V1 + p2g/V2)`` [N/m]: the stiffness at fixed gauge energies (the
    controller's; a friction change ``dF_c`` moves the rest point by ``dF_c / K_E``).
    ``absolute=True``: the same with absolute pressures in the energies (the gas's physical
    internal energy), the diagnostic of the demo's section-3 study."""
    off = P_ATM if absolute else 0.0
    return _spring(p, sc, sc.p1d + off, sc.p2d + off)


def compare(limits: dict, on_samples: dict, on_fresh: dict) -> dict:
    """Worst ``|e_z|`` [mm] (tuning samples, fresh samples) against both bounds, as ratios
    (1.0: at the bound; below 1: beaten)."""
    out = {}
    for name, chk in (("samples", on_samples), ("fresh", on_fresh)):
        e = chk["worst_abs_final_error_mm"]
        out[name] = {
            "worst_abs_final_error_mm": e,
            "worst_abs_final_p_error_MPa": chk["worst_abs_final_p_error_MPa"],
            "ratio_to_bound": e / limits["bound_mm"],
            "ratio_to_bound_energy_stiffness": e / limits["bound_energy_stiffness_mm"],
        }
    return out


def worst_case_error_bound(p: Params, sc: Scenario, spread: float) -> dict:
    """The bound ``2 X F_c / K`` [m] (and its inputs), see the module docstring."""
    K = pneumatic_stiffness(p, sc)
    KE = energy_stiffness(p, sc)
    dF = 2.0 * spread * p.Fc
    return {
        "friction_spread_N": dF,
        "K_adiabatic_N_per_m": K,
        "K_energy_N_per_m": KE,
        "bound_mm": dF / K * 1e3,
        "bound_energy_stiffness_mm": dF / KE * 1e3,
    }
