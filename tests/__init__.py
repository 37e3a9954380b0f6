"""The tde test suite: a package, so helpers import as ``tests.<module>``."""
