"""`python -m ferhal.broker` runs the ferhal-broker daemon."""

import sys

from ferhal.broker.cli import main

sys.exit(main())
