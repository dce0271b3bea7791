# random directed graph: each edge j -> i present with probability p = mean_degree / (N - 1)
name: erdos_renyi
n_subsystems: 2000
weight: 0.01
pattern: [[0.0, 1.0], [1.0, 0.0]]
params:
  mean_degree: 2.0
  seed: 0
  directed: true
