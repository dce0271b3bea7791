name: fully_connected
n_subsystems: 1000
weight: 5.0e-4
pattern: [[0.0, 1.0], [1.0, 0.0]]
params: {}
