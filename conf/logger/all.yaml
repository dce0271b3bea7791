# Both recorders: <run dir>/run.rrd and <run dir>/run.mcap (options as in rerun.yaml / mcap.yaml).
kind: all
decimate: 1
process: false
rerun:
  save: true
  path: null
  spawn: false
  port: 9876
  connect: null
  flush_seconds: 5.0
  flush_rows: 5000
  blueprint: true
  max_graph_nodes: 200
  max_graph_edges: 2000
  decimate: null
mcap:
  path: null
  encoding: json
  writer: foxglove
  chunk_size: 1048576
  chunk_seconds: 1.0
  compression: zstd
  compression_level: 1
  threaded: true
  queue_size: 2
  decimate: null
