backend: sequential
n_jobs: 1
shard_size: null
address: null
progress: false
dashboard: false
