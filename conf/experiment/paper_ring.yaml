# @package _global_
# The paper's ring network (Section V).
defaults:
  - override /topology: ring

experiment_name: paper_ring
topology:
  n_subsystems: 2000
  weight: 0.01
data:
  T: 10
  tau: 0.01
design:
  kappa: 1.0
  mu: 1.0
ism:
  c_rule: fixed
  C: [[1.0, 1.0]]
  region: 5.0e+5             # the paper's largest initial box (Fig. 4): screen the data for it
plant:
  gamma_bound: 20.0
# the paper's reported values, for comparison in metrics.json and Table I
paper:
  topology: ring
  N: 2000
  T: 10
  kappa: 0.9994
  alpha1: 0.1674
  alpha2: 14.2708
  rho: 0.0001
  K: [-44.7986, -14.1349]
  RT_s: 0.2
  MU_mbit: 32.45
