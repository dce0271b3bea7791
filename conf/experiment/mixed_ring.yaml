# @package _global_
# Beyond the paper: a heterogeneous ring, two subsystem classes (ddism_lab.network). Even
# subsystems are the paper's 2-state, single-input subsystem; odd ones a 3-state, 2-input one with its own
# nonlinearities and dictionary. Each class runs Algorithm 1 with its own data/design/ism
# settings; Theorem 3 is composed over the whole ring; the closed loop is simulated with ISM.
defaults:
  - override /topology: ring

experiment_name: mixed_ring
topology:
  n_subsystems: 40
  weight: 0.01
  pattern: null              # per class pair: coupling_patterns below
paper: {}
classes:
  - name: paper
    plant:
      name: paper_nonlinear
      f: ["x1 + x2", "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2)"]
      B: [[0.0], [1.0]]
      gamma: ["20*sin(100*t)"]
      gamma_bound: 20.0
    dictionary: {kind: paper_extended}
    members: {stride: 2, offset: 0}
    data: {T: 10}
    ism: {c_rule: fixed, C: [[1.0, 1.0]], region: 0.0}
  - name: two_input3
    plant:
      name: two_input3
      f: ["x2 - x1", "x1*x3 + sin(x1)", "-x3 + x2**2"]
      B: [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
      gamma: ["10*sin(100*t)", "10*cos(50*t)"]
      gamma_bound: 14.15      # >= |gamma(t)| = 10 sqrt(sin^2 + cos^2 terms) <= 10 sqrt(2)
    dictionary:
      kind: custom
      terms: ["x1*x3", "sin(x1)", "x2**2", "x1**2", "x2*x3"]
    members: {stride: 2, offset: 1}
    data: {T: 20}              # z = 8 and m = 2: [Delta; U] needs T >= z + m
    design: {gain_weight: 0.01}  # bounded K_1 (max_alpha1 alone gives |K| ~ 1e7 with m = 2)
    ism: {c_rule: pseudo_inverse, C: null, region: 0.0}
coupling_patterns:           # receiver<-sender, n_recv x n_send
  paper<-paper: [[0.0, 1.0], [1.0, 0.0]]
  two_input3<-two_input3: [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]
  paper<-two_input3: [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]
  two_input3<-paper: [[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]]
sim:
  scenarios:
    - name: iss_only
      controller: iss_only
      x0_box: 1.0
      horizon: 3.0
    - name: ism
      controller: ism
      x0_box: 10.0
      horizon: 5.0
