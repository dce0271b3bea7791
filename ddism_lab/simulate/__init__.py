"""Closed-loop simulation of the designed network (Section V of the paper).

Every subsystem of the coupled network evolves by the **true** dynamics (eq. ``final_subsys``)

    x_i' = f_i(x_i) + B_i u_i + D_i w_i + B_i gamma_i(x_i, t),   D_i w_i = pattern @ sum_j w_ij x_j,

under ``u_i = u_i*`` (controller ``"iss_only"``) or ``u_i = u_i* + u_i^ISM`` (``"ism"``), with

* ``u_i* = K_i Z_i(x_i)`` (eq. ``lemma_u``) over the designer's dictionary;
* the integral sliding variable ``sigma_i = C_i x_i + zeta_i`` (eq. ``integral sliding variable``)
  with the data-based transient function of eq. ``transient_new``,
  ``zeta_i' = -C_i (F_i Z_i(x_i) + D_i w_i)``, ``F_i = (X+ - D W) G_i`` the data-based closed loop
  of eq. ``lemma_closed`` evaluated on the **full** ``Z_i(x_i)``, and ``zeta_i(0) = -C_i x_i(0)``
  so that ``sigma_i(0) = 0``;
* the unit-vector law ``u_i^ISM = -Theta_i sigma_i / |sigma_i|`` (eq. ``ISM_U``; ``-Theta_i
  sign(sigma_i)`` for ``m = 1``, and 0 at ``sigma_i = 0``). An optional boundary layer
  ``-Theta_i sigma_i / max(|sigma_i|, phi)`` (``boundary_layer = phi > 0``) is **beyond the
  paper** (a standard chattering remedy); ``phi = 0`` is the paper's discontinuous law.

Digital implementation
----------------------
The controller (``u*``, ``u^ISM`` and the update of ``zeta``) runs at the sampling instants
``t_k = k h`` (``h = control_period``, an integer multiple of ``dt``) and its output is held
(zero-order hold). ``zeta`` is integrated by the controller itself at its own rate,
``zeta_{k+1} = zeta_k - h C_i (F_i Z_i(x_k) + D_i w_k)``. The plant (with continuous coupling and
perturbation) is integrated at the fixed step ``dt`` by explicit Euler or classical RK4. With
Euler and ``h = dt`` one step of the closed loop is exactly Euler's method applied to the
nominal data-based closed loop plus the matched residual ``B_i (u^ISM + gamma_i)``.

Quasi-sliding band and the CLF floor
------------------------------------
One held sample moves ``sigma_i`` by ``h (C_i B_i (u^ISM + gamma_i) + delta_i)``, where the
sliding mismatch ``delta_i = C_i (f_i(x) + B_i u_i* + D_i w_i) - C_i (F_i Z_i(x_k) + D_i w_k)``
is Lemma 1's residual of ``Delta G = I`` at the sample ``x_k`` (zero in exact arithmetic; at
``|x| = 5e5`` the dictionary's ``x1**2 = 2.5e11`` turns double rounding of ``F_i`` into
``delta ~ 1e-2``) plus the nominal drift's change over the hold (zero for ``h = dt``). From
``sigma_k`` in ``(0, eps]`` the next sample is ``sigma_k - h C B Theta + h (C B gamma + delta)``,
so the sampled loop holds

    |sigma_i| <= eps_i = h (|C_i B_i| (Theta_i + Gamma_i) + max_t |delta_i|)

from the first step on, while ``|delta_i|`` stays below the ISM margin ``eta_i``
(:func:`ism_margin`). The first term is :func:`sigma_band` (about ``4e-3`` for ``h = 1e-4``,
``Theta = 20.1``, ``Gamma = 20``, ``C B = 1``); both engines measure ``max |delta|`` along the
run (metric ``sliding_mismatch``) and check ``max |sigma|`` against the sum (``sigma_band``;
the nominal term is ``sigma_band_nominal``). The paper's fully connected network from
``[-5e5, 5e5]`` reaches ``4.0113e-3`` against a nominal ``4.0100e-3``: ``h max |delta| =
3.1e-6`` closes the gap. Between samples ``sigma`` is measured with ``zeta`` on its segment
(the controller integrates ``zeta`` a whole period ahead). With
``E_i = B_i (C_i B_i)^-1`` the state splits as ``x_i = xi_i + E_i sigma_i`` where ``xi`` obeys the
nominal network driven by the bounded offset ``E_i sigma_i`` (the matched residual cancels
exactly). Near the origin the nominal loop is linear, ``A_i = F_i[:, :n]``, so ``|x_i|`` is
ultimately bounded by ``r_i = (|E_i| + g_i) eps_i`` with ``g_i = int_0^inf |e^{A_i s} A_i E_i| ds``
(the L1 gain from ``sigma_i`` to ``xi_i``). Without the ISM the whole perturbation acts:
``r_i = Gamma_i int_0^inf |e^{A_i s} B_i| ds``. The **floor** of the CLF test is

    V_floor = clf_floor_factor * sum_i lambda_max(P_i) r_i^2      (proportional to (h (Theta+Gamma))^2
                                                                  with the ISM),

where ``clf_floor_factor`` (default 2) covers the weak coupling and the discretisation. The
test ``clf_bound_ok`` checks ``V(x(t)) <= V(x(0)) e^{-kappa t} + V_floor`` at every recorded step,
with ``kappa`` the network certificate's rate (Theorem 3, eq. ``New9``). The floor is a practical
ultimate bound derived as above, not a theorem of the paper.

Status of a scenario
--------------------
``ok``; ``band_exceeded`` (``max |sigma|`` after the first sample above ``eps``: the sliding
mode was lost, e.g. started outside ``ism.region``); ``stiff`` (the step is unstable for the
closed loop of some subsystem: ``max |R(s lambda)| >= 1`` for the data-based ``A_i`` at
``s = h`` (sampling) or ``s = dt`` (integrator)); ``diverged`` (a state beyond
``divergence_threshold`` or NaN/inf; ``max |sigma|`` is then ``inf``). Each comes with a
warning line and the message names the fix; an ISM scenario that starts outside
``ism.region`` warns before it runs.

Networks of classes
-------------------
A network described by classes (``classes`` with ``plant``, ``dictionary`` and ``members``,
``n_subsystems`` and ``coupling_matrix()``, see :mod:`ddism_lab.simulate.context`) and one
design block per class run in the same fused kernel: per-class generated code, the classes'
rows contiguous, the coupling one sparse matrix over the stacked states. Narrower classes'
components are NaN in ``x_final`` and in the chunks.

Engines
-------
``engine="numba"`` generates one fused loop over the subsystems per step (coupling, plant,
dictionary, controller, transient function, perturbation and the recorded aggregates) from the
validated expressions' :meth:`~ddism_lab.expressions.Expression.to_source` ``(module="math")``
output (with common sub-expressions shared between plant and dictionary; ``sin``/``cos`` of
``|x| <= pi/4`` inline, within an ulp of libm); config text is never evaluated. The generated
module is written to a cache directory (``$DDISM_LAB_KERNEL_CACHE`` or
``~/.cache/ddism_lab/kernels``) and compiled with numba's on-disk cache, so a given (plant,
dictionary, coupling kind) kernel is compiled once per machine; with ``sim.n_jobs > 1`` the
parent compiles it before the workers start (the log says when and for how long). ``engine="numpy"`` is the plain vectorised reference
(one numpy step at a time) with the same discrete-time algorithm.

Examples
--------
>>> import numpy as np
>>> from ddism_lab.simulate import draw_initial_states
>>> draw_initial_states(3, 2, (-1.0, 1.0), seed=0).shape
(3, 2)
>>> np.array_equal(draw_initial_states(5, 2, 1.0, seed=0)[3],
...                draw_initial_states(9, 2, 1.0, seed=0)[3])  # independent of N and chunking
True

Layout
------
``settings`` (the validated ``sim`` group) - ``rng`` (counter-based streams, one mixer) -
``straightline`` (code from expressions) - ``codegen`` (kernel source) - ``cache`` (generated
modules on disk) - ``context`` (design rows in storage order, one or several classes) -
``bounds`` (band, CLF floor, ISM margin, step amplification) - ``params`` (the engines' named
interface) - ``engines`` (numba kernel, numpy reference) - ``loop`` (:func:`simulate`) -
``progress`` (per-scenario progress) - ``scenarios`` (:func:`simulate_from_config`, streaming
from worker processes).
"""

from ddism_lab.simulate.bounds import (
    clf_floor,
    ism_input_mismatch,
    ism_margin,
    sigma_band,
    sigma_band_of,
    transient_mismatch,
)
from ddism_lab.simulate.cache import _load_kernel_module
from ddism_lab.simulate.codegen import _generate_module_source, _KernelSpec
from ddism_lab.simulate.loop import SimResult, simulate
from ddism_lab.simulate.rng import _stream_key, _uniform_np, draw_initial_states
from ddism_lab.simulate.scenarios import simulate_from_config
from ddism_lab.simulate.settings import (
    CONTROLLERS,
    ENGINES,
    INTEGRATORS,
    PERTURBATIONS,
    PerturbationSettings,
    ScenarioSettings,
    SimConfigError,
    SimSettings,
    SimulationError,
)

__all__ = [
    "CONTROLLERS",
    "ENGINES",
    "INTEGRATORS",
    "PERTURBATIONS",
    "PerturbationSettings",
    "ScenarioSettings",
    "SimConfigError",
    "SimResult",
    "SimSettings",
    "SimulationError",
    "clf_floor",
    "draw_initial_states",
    "ism_input_mismatch",
    "ism_margin",
    "sigma_band",
    "sigma_band_of",
    "simulate",
    "simulate_from_config",
    "transient_mismatch",
    # internals used by the tests and benchmarks
    "_KernelSpec",
    "_generate_module_source",
    "_load_kernel_module",
    "_stream_key",
    "_uniform_np",
]
