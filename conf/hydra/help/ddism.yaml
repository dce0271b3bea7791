# `ddism-lab --help` (Hydra's app help template; `--hydra-help` shows Hydra's own flags).
app_name: ddism-lab

header: |
  ddism-lab: data-driven integral sliding-mode control of large-scale networks with unknown
  dynamics (Samari, Incremona, Ferrara, Lavaei). From two data trajectories per subsystem it
  designs the ISS gains (Theorem 2), certifies the network (Theorem 3, small gain) and adds the
  integral sliding-mode layer (Lemmas 1-3); then it simulates the closed loop and records it.

  Usage: ddism-lab [-m] [group=option ...] [key=value ...]

footer: |
  == Common commands ==
    ddism-lab experiment=smoke                 quick check: 8 subsystems, short simulation
    ddism-lab                                  the paper's ring network (N = 2000)
    ddism-lab experiment=paper_star sim=paper  a paper network with the paper's figures
    ddism-lab experiment=smoke sim=none        design only, no simulation
    ddism-lab experiment=smoke logger=all      also record run.rrd (Rerun) and run.mcap
    ddism-lab -m experiment=smoke seed=0,1,2 design.kappa=0.5,1   a sweep (one job per combination)
    ddism-lab -m ... hydra.sweep.dir=DIR resume=true                re-run only the missing jobs
    ddism-lab --config-dir DIR experiment=mine your own experiment file DIR/experiment/mine.yaml
    ddism-lab experiment=smoke --cfg job       print the composed config and exit
    ddism-table outputs/multirun/*             gather runs into Table I (CSV, Markdown, LaTeX)

  == Where outputs go ==
    outputs/runs/<experiment>/<date>_<time>_<suffix>/   (sweeps: outputs/multirun/<...>/<job>/)
    under the directory in the DDISM_ROOT environment variable (default: the current one;
    paths.output_dir moves them):
    config.yaml, metrics.json, design.parquet, timings.json, figures/, ddism_lab.log, then
    COMPLETE last; FAILED (with the reason) instead when the run did not finish.

  == Exit codes ==
    0 certified   1 not certified   2 config error (nothing designed)   3 the run raised
    4 too large (memory estimate) or out of memory   130 interrupted (Ctrl-C)   143 SIGTERM
    A sweep exits with the largest code of its jobs.

  Use --hydra-help for Hydra's own flags; README.md for the full guide.

template: |
  ${hydra.help.header}
  == Config groups (group=option) ==
  $APP_CONFIG_GROUPS

  (data, design, ism: Algorithm 1 and Theorem 2 settings; plant, dictionary, topology: the
  network; sim: closed-loop scenarios; logger: Rerun/MCAP recording; parallel: loky, dask or
  sequential shards; experiment: a whole run in one file; schema: the key checks)

  == Flags ==
    -m, --multirun      one job per combination of comma-separated values
    --cfg job|hydra|all print the composed config instead of running (--resolve to resolve)
    -cd, --config-dir D add D to the config search path (D/experiment/*.yaml, D/plant/*.yaml ...)
    -cn, --config-name  another primary config
    -i, --info          Hydra's information (searchpath, defaults-tree, plugins, ...)
    --hydra-help        every Hydra flag

  == Config (override any key: key=value; add a key only a schema knows with +key=value) ==
  Every key is checked: unknown keys are refused with a did-you-mean hint.
  Show the whole composed config with: ddism-lab [overrides] --cfg job

  ${hydra.help.footer}
