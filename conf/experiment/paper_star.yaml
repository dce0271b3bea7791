# @package _global_
# The paper's star network (Section V).
defaults:
  - override /topology: star

experiment_name: paper_star
topology:
  n_subsystems: 2000
  weight: 0.01
data:
  T: 10
  tau: 0.01
design:
  kappa: 1.5
  mu: 0.7
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  region: 5.0e+5             # the paper's largest initial box (Fig. 4): screen the data for it
plant:
  gamma_bound: 20.0
# the paper's reported values, for comparison in metrics.json and Table I
paper:
  topology: star
  N: 2000
  T: 10
  kappa: 0.0042379
  alpha1: 0.1909
  alpha2: 18.2521
  rho: 0.00014286
  K: [-50.088, -14.1279]
  RT_s: 0.2
  MU_mbit: 32.45
