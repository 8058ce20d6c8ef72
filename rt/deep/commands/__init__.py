"""Command-line modules of ``rt deep`` (each: a ``Config`` dataclass and ``run(cfg)``)."""
