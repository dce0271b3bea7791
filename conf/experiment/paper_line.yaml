# @package _global_
# The paper's line network (Section V).
defaults:
  - override /topology: line

experiment_name: paper_line
topology:
  n_subsystems: 2000
  weight: 0.01
data:
  T: 10
  tau: 0.01
design:
  kappa: 0.33
  mu: 0.15
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  region: 5.0e+5             # the paper's largest initial box (Fig. 4): screen the data for it
plant:
  gamma_bound: 20.0
# the paper's reported values, for comparison in metrics.json and Table I
paper:
  topology: line
  N: 2000
  T: 10
  kappa: 0.3285
  alpha1: 0.4373
  alpha2: 9.4299
  rho: 0.00066667
  K: [-11.3491, -4.3779]
  RT_s: 0.2
  MU_mbit: 32.45
