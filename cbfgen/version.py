"""cbfgen's version: in every generated file's banner and every cache key."""

__all__ = ["__version__"]

__version__ = "0.1.0"
