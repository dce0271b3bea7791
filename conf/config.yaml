# ddism_lab root config. `ddism-lab experiment=paper_ring` fixes a whole run in one file.
# The schema (ddism_lab/config.py: RootConf) types every group; it is registered when
# ddism_lab.config is imported and is optional so that a bare compose still works.
defaults:
  - optional schema@_global_: ddism
  - _self_
  - plant: paper_nonlinear
  - dictionary: paper_extended
  - topology: ring
  - data: default
  - design: default
  - ism: default
  - sim: default
  - checks: default
  - logger: none
  - parallel: loky
  - paths: default
  - experiment: paper_ring
  - optional local: default
  - override hydra/help: ddism

seed: 0
experiment_name: custom
# resume=true: a relaunched sweep (same hydra.sweep.dir) skips jobs whose folder already holds
# COMPLETE + metrics.json for the same config, and re-runs the others.
resume: false
paper: {}

# Run folders: readable date and time plus a suffix unique to the launch (${ddism_unique:},
# registered by ddism_lab.config), so runs and sweeps started in the same second never share one.
hydra:
  run:
    dir: ${paths.output_dir}/runs/${experiment_name}/${now:%Y-%m-%d_%H-%M-%S}_${ddism_unique:}
  sweep:
    dir: ${paths.output_dir}/multirun/${now:%Y-%m-%d_%H-%M-%S}_${ddism_unique:}
    subdir: ${hydra.job.num}
  job:
    name: ddism_lab
    chdir: false
