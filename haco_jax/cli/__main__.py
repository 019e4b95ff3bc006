"""``python -m haco_jax.cli ...``: the ``haco`` command (used by the sweep's trials and experiments/)."""

import sys

from haco_jax.cli.commands import main

sys.exit(main())
