# rows x cols grid, 4-neighbour coupling (rows/cols: either, both, or neither for a square N)
name: grid
n_subsystems: 1024
weight: 0.01
pattern: [[0.0, 1.0], [1.0, 0.0]]
params:
  rows: null
  cols: null
  periodic: false
