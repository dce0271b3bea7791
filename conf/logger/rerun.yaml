# Rerun recording: <run dir>/run.rrd (open with `rerun run.rrd`), optionally a live viewer.
# e.g. `ddism-lab logger=rerun logger.rerun.spawn=true` or `logger.rerun.connect=rerun+http://HOST:9876/proxy`
kind: rerun
decimate: 1            # record integration steps with step % decimate == 0
process: false         # true: record in a child process (overlaps the run if a core is free; ~1 s to start)
rerun:
  save: true           # write run.rrd
  path: null           # file name inside the run dir (default run.rrd)
  spawn: false         # start a local viewer and stream to it
  port: 9876           # port of the spawned viewer
  connect: null        # gRPC url of a running viewer
  flush_seconds: 5.0   # send buffered samples at least every 5 simulated seconds ...
  flush_rows: 5000     # ... or once this many are buffered (few large sends are cheap)
  blueprint: true      # send the default layout (paper-like figures + design tab)
  max_graph_nodes: 200 # topology drawn with at most this many nodes (a sample beyond)
  max_graph_edges: 2000
  decimate: null       # null -> logger.decimate
