"""`python -m interact_client` is the `interact-client` command."""

import sys

from .cli import main

sys.exit(main())
