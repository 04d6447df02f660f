"""Fitting plant parameters to rig logs by multiple shooting (the numerical core of `identify`).

Where each part lives (this module only re-exports them): :mod:`identify.segments` (the logs cut
into segments, their noise weights), :mod:`identify.coords` (bounds and coordinates),
:mod:`identify.model` (a segment's simulation and residuals), :mod:`identify.jacobian`
(batched Jacobians, the devices), :mod:`identify.normal` (normal equations, Schur complement),
:mod:`identify.localfit` (locals, friction modes and initial spools with the globals held),
:mod:`identify.lm` (the search and Levenberg-Marquardt), :mod:`identify.scans` (the scans
across stick-slip steps), :mod:`identify.curvature` (the covariance), :mod:`identify.second`
(the scipy second opinion).

Objective. Each log is cut into segments of ``L`` periods (default 50 ms). Every segment is
simulated from its own initial state with the log's voltages held per period (the plant of
``pneuleg_jax.plant.period``, the step ``pneuleg_jax.open_loop`` scans), so a long log cannot
make the fit diverge. The states no sensor measures are estimated:

- the spools, from the voltages before the segment through the valve lag (eq. 6, with the
  free ``tau_v``). No log says where the spools were at its first row (CONTRACT): a step
  recorded from its first sample starts with them at null, a log cut from a longer run wherever
  the last commands left them. The first segment of each log therefore carries two more locals,
  the spools' initial positions (as voltage equivalents ``K_v (u_eq - u_0)``, from rest for
  the first voltage, held there by a weak prior of ``SIGMA_SPOOL_PRIOR``); its starting value
  is the better by cost of "at rest for the first voltage" and "at null" (:func:`spool_starts`).
  Later segments start ``PRE_WINDOW`` periods of voltage after it, where the initial spool has
  decayed by ``exp(-PRE_WINDOW Tc / tau_v)``;
- the friction mode: a segment starts at rest (``plant.initial_state``: held by static friction
  unless the applied force exceeds the break-away force) or sliding at ``v0``. The first guess
  is the encoder's (at rest where it reads the same count over the +-5 samples around the
  segment's first row); :func:`reseat_locals` then chooses per segment by cost. A resting piston
  whose force lies between ``Fc`` and ``Fs`` (common after a closed-loop move) stays put in the
  rig, but a start sliding at ``v0 ~ 0`` would accelerate it;
- the velocity ``v0`` of a sliding start, a free variable per segment, started from the
  encoder's least-squares slope over +-5 samples and held to it by a weak prior (sigma
  ``SIGMA_V_PRIOR``) that keeps it defined where it has no effect (a start at rest);
- ``z0 p10 p20`` are free variables per segment too (the measured values are noisy).

Residuals are the measurement errors over every sample of every segment divided by the
channel's noise (``Segments.weight``: per log and channel, estimated from the log itself by
:mod:`identify.noise`; ``SIGMA_Z`` and ``SIGMA_P``, the assumed sensor figures, only where a
log cannot tell), so the cost is a chi-square and its curvature gives the intervals.

Free parameters live in a bounded space: ``eta = lo + (hi - lo) sigmoid(w)``, with ``eta`` the
logarithm of a positive parameter (``Fs Fc Bv tau_v Cd``) or the value of a valve null
(``u0_1 u0_2``, realised as a shift of that valve's logged voltages); ``Fs`` beside ``Fc`` is
fitted as ``log(Fs / Fc)`` (``FS_RATIO``). ``xi = T eta`` are the parameters' own coordinates
(log ``Fs`` and so on) in which intervals and correlations are reported. ``Cd`` stands for the flow
gain: ``Cd``, ``Kv`` and ``Kva`` enter the model only as the product ``Cd Kv Kva`` (MODEL.md),
so ``Kv`` and ``Kva`` stay at their given values and ``Cd`` carries the product.

Derivatives. The Jacobian of every residual with respect to the global parameters and to each
segment's four local variables is built from forward differences of batched (vmapped)
rollouts: on a CPU a reverse-mode gradient of the segments' rollouts cost tens of forward
passes and ``jax.jacfwd`` of them compiled for minutes, a batched forward pass in seconds.
Each segment's locals touch only that segment's residuals, so the 4 local columns cost 4
rollouts for all segments together. The curvature at the optimum, computed once, uses
forward-mode AD instead (:func:`_jacobian_ad`).

Solvers: ``search`` runs several starts under ``vmap`` with ``optax.adam`` on the globals (the
gradient ``J^T r`` exact from the Jacobian) and a Gauss-Newton step on each segment's locals per
iteration; :func:`refine` finishes the best starts together: Levenberg-Marquardt with the block
(Schur complement) normal equations, the locals re-seated between its rounds; :func:`polish`
then scans each parameter in turn across the cost's steps, Levenberg-Marquardt again from any
lower point; ``curvature`` gives the covariance of the globals with the locals eliminated,
``s^2 (J^T J)^-1`` with the residual variance ``s^2`` (and a cluster-robust one). The
stick-slip events make the cost rugged: Levenberg-Marquardt from a start far from the optimum,
or even from one a few per cent off in ``F_c``, stops in another local optimum (measured), so
the fit starts from the logs' own equation-error estimate (:mod:`identify.initial`) beside the
guess and the search's best, and the scans carry it across the steps.
"""

from .coords import AT_BOUND as AT_BOUND
from .coords import BOUNDS as BOUNDS
from .coords import DEFAULT_FREE as DEFAULT_FREE
from .coords import FS_RATIO as FS_RATIO
from .coords import LEAKS as LEAKS
from .coords import Bound as Bound
from .coords import coordinate_bound as coordinate_bound
from .coords import dxi_dw as dxi_dw
from .coords import eta_bounds as eta_bounds
from .coords import initial_values as initial_values
from .coords import model_of as model_of
from .coords import random_w as random_w
from .coords import values_of as values_of
from .coords import values_to_xi as values_to_xi
from .coords import w_of as w_of
from .coords import w_to_xi as w_to_xi
from .coords import xi_to_values as xi_to_values
from .coords import xi_to_w as xi_to_w
from .curvature import Curvature as Curvature
from .curvature import _one as _one
from .curvature import curvature as curvature
from .jacobian import FD_STEP_LOCAL as FD_STEP_LOCAL
from .jacobian import FD_STEP_W as FD_STEP_W
from .jacobian import jacobian_ad_b as jacobian_ad_b
from .jacobian import jacobian_b as jacobian_b
from .jacobian import local_jacobian_b as local_jacobian_b
from .jacobian import residuals_b as residuals_b
from .lm import FitResult as FitResult
from .lm import levenberg_marquardt as levenberg_marquardt
from .lm import refine as refine
from .lm import search as search
from .localfit import SWITCH_GAIN as SWITCH_GAIN
from .localfit import encoder_modes as encoder_modes
from .localfit import fit_locals as fit_locals
from .localfit import reseat_locals as reseat_locals
from .localfit import segment_costs as segment_costs
from .localfit import spool_starts as spool_starts
from .model import N_PRIOR as N_PRIOR
from .model import _arrays as _arrays
from .model import segment_residuals as segment_residuals
from .model import simulate_segment as simulate_segment
from .normal import cost as cost
from .normal import lm_step as lm_step
from .normal import local_gn_step as local_gn_step
from .normal import normal_diagonals as normal_diagonals
from .normal import predicted_cost as predicted_cost
from .scans import SCAN as SCAN
from .scans import polish as polish
from .scans import scan as scan
from .second import second_opinion as second_opinion
from .segments import LOCAL_SCALE as LOCAL_SCALE
from .segments import N_LOCAL as N_LOCAL
from .segments import N_SEGMENT_LOCAL as N_SEGMENT_LOCAL
from .segments import PRE_WINDOW as PRE_WINDOW
from .segments import SIGMA_P as SIGMA_P
from .segments import SIGMA_SPOOL_PRIOR as SIGMA_SPOOL_PRIOR
from .segments import SIGMA_V_PRIOR as SIGMA_V_PRIOR
from .segments import SIGMA_Z as SIGMA_Z
from .segments import SLOPE_HALF as SLOPE_HALF
from .segments import Config as Config
from .segments import Segments as Segments
from .segments import _slope as _slope
from .segments import make_segments as make_segments
from .segments import n_real_segments as n_real_segments
