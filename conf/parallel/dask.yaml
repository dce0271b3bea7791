backend: dask
n_jobs: -1
shard_size: null
address: null              # e.g. tcp://scheduler:8786; null starts a local cluster
progress: true
dashboard: false           # true: serve Dask's dashboard (the link is printed)
