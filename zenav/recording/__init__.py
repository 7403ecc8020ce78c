"""The file formats of recorded data, shared by the services that write and replay them.

- :mod:`.mcapio`: zenav's MCAP recordings (the recorder writes them; `zenav replay`, the lidar's
  replay source and the chaos analysis read them), with :mod:`.schemas` (each message type's
  JSON schema, embedded in the file) and :mod:`.replay` (re-timing recorded samples);
- :mod:`.carmen`: CARMEN logs (``.clf``) with ground-truth relations, the public SLAM benchmarks
  the lidar replays and the mapper's benchmark scores.

Pure file I/O: nothing here imports Zenoh or a service.
"""
