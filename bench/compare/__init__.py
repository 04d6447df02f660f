"""JAX against SciPy and CasADi on the same model, the same machine, in one run (issue 7).

    .venv/bin/python -m bench.compare [--quick]     # writes bench/results.json, bench/RESULTS.md

The contenders, each what a Python user would otherwise write:

- **JAX**: this project's rollout (:func:`pneuleg_jax.closed_loop`, default :class:`Settings`:
  exact stick-slip, one ETDRK4 step per 1 ms period), ``jit``; batches through
  :func:`pneuleg_jax.montecarlo.run_values` (``vmap``, sharded over two CPU devices); gradients by
  ``jax.grad`` (reverse) and ``jax.jacfwd`` (forward).
- **SciPy**: ``tests/reference.py``, the independent NumPy right-hand side integrated by
  ``solve_ivp`` (LSODA) with the stick-slip handled by terminal events, period by period. Its
  tolerance is calibrated in the run: the loosest of ``rtol = atol_scale = 1e-3 .. 1e-8`` whose
  final position is within 0.005 mm of the fine reference AND whose largest position error over
  the trajectory is no larger than JAX's (equal accuracy). Batches are a Python loop, timed on a
  subset and scaled; gradients by central finite differences.
- **CasADi**: the smoothed plant of :mod:`tune.smooth` (tanh friction, stop springs, classical
  RK4, two steps per period; the model's own equations, the same source JAX evaluates, via
  :mod:`pneuleg_jax.xp`) as an SX function
  of one controller period, ``mapaccum`` over the periods, ``map`` with two threads over a batch,
  CasADi's AD for the gradient; each in CasADi's virtual machine and code-generated (C, gcc -O2,
  loaded with ``casadi.external``). Its accuracy is that of the smoothed fixed-step model.

The fine reference is ``tests/reference.py`` with Radau at ``rtol = atol_scale = 1e-10``. The
gradient is of a trajectory loss (:func:`loss_np`) with respect to the identification parameters
``Fs Fc Bv tau_v Cd``, against a fixed target trajectory (the fine reference at perturbed values).

Each (contender, task) runs in its own subprocess of this one (one process tree), which reports
its peak resident memory (``ru_maxrss``) and the resident memory once its imports and inputs were
ready. Times are medians of repeated runs after compilation; compile times are reported apart.
"""
