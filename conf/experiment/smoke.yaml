# @package _global_
# A tiny, fast end-to-end run for tests and first contact.
defaults:
  - override /topology: ring

experiment_name: smoke
topology:
  n_subsystems: 8
  weight: 0.01
design:
  kappa: 1.0
  mu: 1.0
parallel:
  n_jobs: 1
  progress: false
paper: {}
# short closed-loop scenarios so the end-to-end check stays quick: for 8 subsystems one process
# is faster than starting scenario workers, and PNG figures suffice for a first look
sim:
  n_jobs: 1
  figure_formats: [png]
  scenarios:
    - name: iss_only
      controller: iss_only
      x0_box: 1.0
      horizon: 0.5
    - name: ism
      controller: ism
      x0_box: 1.0
      horizon: 0.5
# the equivalent-control check re-simulates the ISM at every step (about 1.7 s here): off in
# the quick check, on by default elsewhere (checks.equivalent=true turns it on)
checks:
  equivalent: false
