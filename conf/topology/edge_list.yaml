# any graph from a CSV edge list (header i,j[,weight]; x_j enters subsystem i), e.g.
#   ddism-lab topology=edge_list topology.params.path=edges.csv topology.n_subsystems=500
name: edge_list
n_subsystems: ???           # required (must cover max(i, j) + 1)
weight: 0.01                # weight of rows without one
pattern: [[0.0, 1.0], [1.0, 0.0]]
params:
  path: ???
