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
