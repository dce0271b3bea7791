name: ring
n_subsystems: 2000
weight: 0.01
# D_ij = weight * pattern (the paper couples x_j2 into x_i1 and x_j1 into x_i2)
pattern: [[0.0, 1.0], [1.0, 0.0]]
params: {}
