"""Test configuration: the suite runs on the CPU in float64 (set here, never in the library)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import pneuleg_jax as pj  # noqa: E402
from pneuleg_jax.excitation import random_steps  # noqa: E402

# The hard open-loop case of the foundation issue: 3 s of random valve steps (held 20 to 80 ms,
# up to +-1.6 V around the null). Seed 64 drives the piston into both stops (about 0.38 s at the
# bottom, 0.26 s at the top), sticks it and breaks it loose 9 and 14 times, reverses it 23 times,
# and takes the chambers from atmosphere to above the supply (the moving piston compresses them).
HARD_SEED = 64
HARD_N = 3000
HARD_START = {"z0": 0.125, "p10": 0.2e6, "p20": 0.2e6}


@pytest.fixture(scope="session", autouse=True)
def own_compilation_cache(tmp_path_factory):
    """The commands' compilation cache (``pneuleg.runtime``) in this run's temporary folder,
    which pytest removes with its old runs: the suite neither reuses nor fills the user's, so a
    second run is as cold as CI's clean clone. Under xdist the workers' folders share a parent:
    one cache for the run. Subprocesses inherit it from the environment."""
    base = tmp_path_factory.getbasetemp()
    folder = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "compilation-cache"
    os.environ["PNEULEG_CACHE_DIR"] = str(folder)


@pytest.fixture(scope="session")
def hard_case():
    """Voltages (N+1 rows) and start of the hard open-loop case, and its SciPy reference."""
    import reference

    u1, u2 = random_steps(HARD_SEED, HARD_N + 1)
    ref = reference.open_loop_reference(
        reference.DEFAULT_PARAMS, u1[:-1], u2[:-1], 1e-3, method="LSODA", **HARD_START
    )
    return {"u1": u1, "u2": u2, "ref": ref, **HARD_START}


@pytest.fixture(scope="session")
def paper_reference():
    """The paper's scenario, 1 s, from the SciPy reference (Radau, rtol 1e-10)."""
    import reference

    return reference.closed_loop_reference(
        reference.DEFAULT_PARAMS, reference.PAPER_GAINS, reference.PAPER_SCENARIO, 1.0
    )


def as_np(traj: pj.Trajectory) -> dict:
    return {k: np.asarray(v) for k, v in traj._asdict().items()}


def run_hard_case(case: dict, n_sub: int | None = None) -> dict:
    """The model on the hard open-loop case, as numpy arrays (default settings unless n_sub)."""
    st = pj.Settings() if n_sub is None else pj.Settings(n_sub=n_sub)
    u1, u2 = (jax.numpy.asarray(case[k]) for k in ("u1", "u2"))
    p = pj.Params()
    return as_np(pj.open_loop(p, u1, u2, 1e-3, case["z0"], case["p10"], case["p20"], st))
