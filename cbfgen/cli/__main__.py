"""``python -m cbfgen.cli``: the command line."""
import sys

from cbfgen.cli.app import main

sys.exit(main())
