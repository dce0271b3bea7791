# @package _global_
# The paper's binary tree network (Section V).
defaults:
  - override /topology: binary_tree

experiment_name: paper_binary_tree
topology:
  n_subsystems: 4095
  weight: 0.01
data:
  T: 10
  tau: 0.01
design:
  kappa: 0.5
  mu: 1.2
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  region: 5.0e+5             # the paper's largest initial box (Fig. 4): screen the data for it
plant:
  gamma_bound: 20.0
# the paper's reported values, for comparison in metrics.json and Table I
paper:
  topology: binary_tree
  N: 4095
  T: 10
  kappa: 0.499
  alpha1: 0.1676
  alpha2: 11.1583
  rho: 8.3333e-05
  K: [-34.9103, -12.5503]
  RT_s: 0.2
  MU_mbit: 134.6
