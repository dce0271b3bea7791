# The paper's nonlinear subsystem (eq. ex1): true dynamics, used by data collection and the
# simulator only. The designer never sees this group.
name: paper_nonlinear
f:
  - "x1 + x2"
  - "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2)"
B: [[0.0], [1.0]]
gamma: ["20*sin(100*t)"]
gamma_bound: 20.0
