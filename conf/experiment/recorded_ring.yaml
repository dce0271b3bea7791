# @package _global_
# Design from recorded data: the example data set examples/data/ring50_noisy.parquet
# (50 subsystems of the paper's ring, states measured with noise std 1e-4, no derivative
# columns; made by experiments/make_recorded_example.py). README, "Your own data".
#
# The plant group is the paper's: the designer uses only its sizes (n from f, m from B) and the
# known perturbation bound gamma_bound; f and B serve the closed-loop simulator (here the data
# did come from this plant, so the simulation is an honest check of the recorded-data design).
defaults:
  - override /topology: ring

experiment_name: recorded_ring
topology:
  n_subsystems: 50
  weight: 0.01
data:
  source: recorded
  path: examples/data/ring50_noisy.parquet   # relative: the working directory, else the repository
  tau: 0.01                    # the file's sampling (checked against its time stamps)
  T: 45                        # informative only: the samples come from the file (46 - forward's 1)
  derivative: forward          # states only: forward differences match the held input (README)
  x0_tol: 1.0e-3               # the two experiments' first samples differ by the noise (1e-4)
design:
  kappa: 1.0
  mu: 1.0
  robust: true                 # noise-aware: the m_i dominant input directions only
  residual_tol: 0.1            # the data equations hold to the derivative estimate's bias
  eq_tol: 1.0e-2
  b_tol: 1.0
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  b_estimator: joint           # B_i from one least-squares fit of both experiments
  region: 1.0                  # the ISM box |x| <= 1 ...
  theta_rule: robust           # ... with the predicted mismatch over it carried into Theta_i
plant:
  gamma_bound: 20.0
paper: {}
sim:
  enabled: false               # `sim.enabled=true` simulates the design on the true plant
