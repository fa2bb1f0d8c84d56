"""The teacher job: ``job`` (the frozen day teacher's prior depth sequences, by Ray Data, into
shards) and ``config`` (its settings, no torch)."""
