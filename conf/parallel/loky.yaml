backend: loky
n_jobs: 2
shard_size: null           # null = automatic
address: null
progress: true
dashboard: false
collect_ahead: true         # workers collect Algorithm 1's next round of their failed subsystems at once (same numbers)
