backend: dask
n_jobs: -1
shard_size: null
address: null              # e.g. tcp://scheduler:8786; null starts a local cluster
progress: true
dashboard: false           # true: serve Dask's dashboard (the link is printed)
collect_ahead: true         # workers collect Algorithm 1's next round of their failed subsystems at once (same numbers)
