"""What several test modules share: paths, random states, independent expectations (the IDM in
closed form, finite differences of a user model, the QP's cost), the C build and sanitizer
helpers, the command-line assertions and the crash-safety helpers.

Test modules import it as ``from support.<module> import <name>`` (``pythonpath = ["tests"]`` in
pyproject.toml); no test module imports another test module or ``conftest``. The fixtures, the
session's shared compile cache among them, are in ``tests/conftest.py``.
"""
