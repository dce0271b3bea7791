# @package _global_
# The paper's fully connected network (Section V).
defaults:
  - override /topology: fully_connected

experiment_name: paper_fully_connected
topology:
  n_subsystems: 1000
  weight: 0.0005
data:
  T: 10
  tau: 0.01
design:
  kappa: 2.0
  mu: 1.0
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  region: 5.0e+5             # the paper's largest initial box (Fig. 4): screen the data for it
plant:
  gamma_bound: 20.0
# the paper's reported values, for comparison in metrics.json and Table I
paper:
  topology: fully_connected
  N: 1000
  T: 10
  kappa: 0.0688
  alpha1: 0.1292
  alpha2: 15.9241
  rho: 0.00024975
  K: [-64.2573, -16.247]
  RT_s: 0.2
  MU_mbit: 8.8
