"""The command line (``cbfgen``), thin over the API: :mod:`.app` (the parser, ``compile`` and
``simulate``), :mod:`.reproduce`, :mod:`.traffic`, :mod:`.compare` and :mod:`.common`.

``main`` is loaded on first use, so that importing one command's module does not load the
others (they depend one way: app → reproduce, traffic, compare → common).
"""

__all__ = ["main"]  # noqa: F822 - main is provided lazily by the module __getattr__ below


def __getattr__(name: str):
    if name == "main":
        from cbfgen.cli.app import main

        return main
    raise AttributeError(f"module 'cbfgen.cli' has no attribute {name!r}")
