# periodic grid: every subsystem has 4 neighbours
name: torus
n_subsystems: 1024
weight: 0.01
pattern: [[0.0, 1.0], [1.0, 0.0]]
params:
  rows: null
  cols: null
