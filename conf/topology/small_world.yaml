# Watts-Strogatz: ring lattice with k neighbours, each edge rewired with probability beta
name: small_world
n_subsystems: 2000
weight: 0.01
pattern: [[0.0, 1.0], [1.0, 0.0]]
params:
  k: 2
  beta: 0.1
  seed: 0
