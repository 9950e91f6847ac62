"""`python -m delfly_bringup.cli ...`: what tools/bin/delfly runs."""

import os
import sys

try:
    from delfly_bringup.cli.main import main

    sys.exit(main())
except KeyboardInterrupt:  # Ctrl-C while the command is still importing: no traceback
    sys.exit(130)
except BrokenPipeError:  # `delfly interface show ... | head`: the reader has gone
    os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    sys.exit(0)
