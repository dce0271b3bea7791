backend: loky
n_jobs: 2
shard_size: null           # null = automatic
address: null
progress: true
dashboard: false
