# MCAP log: <run dir>/run.mcap (open in Foxglove: Open local file), JSON-schema channels.
kind: mcap
decimate: 1            # record integration steps with step % decimate == 0
process: false         # true: record in a child process (overlaps the run if a core is free; ~1 s to start)
mcap:
  path: null           # file name inside the run dir (default run.mcap)
  encoding: json       # json (JSON schema) | cdr (ROS 2 ros2msg float64 fields: cheaper to write)
  writer: foxglove     # foxglove (foxglove-sdk's Rust writer) | mcap (pure-Python mcap Writer, ~3.5x slower)
  chunk_size: 1048576  # uncompressed bytes per chunk (at most)
  chunk_seconds: 1.0   # a chunk never spans more than one simulated second; a crash loses <= ~1 s
  compression: zstd    # zstd | lz4 | none
  compression_level: 1
  threaded: true       # encode/compress/write in a background thread
  queue_size: 2        # blocks waiting for the writer thread
  decimate: null       # null -> logger.decimate
