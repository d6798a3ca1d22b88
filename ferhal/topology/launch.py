"""Run one tool's ``main`` in a child process: ``python -m ferhal.topology.launch module:function ARGS``.

The supervisor starts components this way so that they use the same interpreter and installation
as ``ferhal run`` itself, wherever the console scripts were installed.
"""

from __future__ import annotations

import importlib
import signal
import sys

# Until the tool installs its own handlers, the runner's SIGINT (Ctrl-C) ends the child quietly,
# as its SIGTERM does, instead of a KeyboardInterrupt traceback in the middle of an import.
signal.signal(signal.SIGINT, signal.SIG_DFL)


def main() -> int:
    """Import ``module:function`` from argv[1] and call it with the remaining arguments."""
    if len(sys.argv) < 2 or ":" not in sys.argv[1]:
        print("usage: python -m ferhal.topology.launch module:function [args...]", file=sys.stderr)
        return 2
    module, _, func = sys.argv[1].partition(":")
    sys.argv = [module.rsplit(".", 1)[-1], *sys.argv[2:]]
    return int(getattr(importlib.import_module(module), func)(sys.argv[1:]) or 0)


if __name__ == "__main__":
    sys.exit(main())
