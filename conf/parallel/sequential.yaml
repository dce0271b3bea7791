backend: sequential
n_jobs: 1
shard_size: null
address: null
progress: false
dashboard: false
collect_ahead: true         # workers collect Algorithm 1's next round of their failed subsystems at once (same numbers)
