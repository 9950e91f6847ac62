"""`python -m delfly_ssl_learner.cli ...`: what tools/bin/delfly runs."""

import sys

from delfly_ssl_learner.cli.main import main

sys.exit(main())
