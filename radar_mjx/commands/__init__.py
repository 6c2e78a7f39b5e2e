"""One module per CLI verb: a frozen config dataclass (its fields are the flags) and `run(cfg) -> dict`.

`run` returns the one-line JSON summary that the CLI prints last.
"""
