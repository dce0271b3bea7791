# ddism_lab root config. `ddism-lab experiment=paper_ring` fixes a whole run in one file.
defaults:
  - _self_
  - plant: paper_nonlinear
  - dictionary: paper_extended
  - topology: ring
  - data: default
  - design: default
  - ism: default
  - sim: default
  - logger: none
  - parallel: loky
  - paths: default
  - experiment: paper_ring
  - optional local: default

seed: 0
experiment_name: custom
paper: {}

hydra:
  run:
    dir: ${paths.output_dir}/runs/${experiment_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: ${paths.output_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
