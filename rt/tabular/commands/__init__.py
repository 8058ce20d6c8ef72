"""``rt tabular`` sub-commands: one module each, with a ``Config`` dataclass and ``run``."""
