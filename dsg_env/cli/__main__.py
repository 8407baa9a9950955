"""``python -m dsg_env.cli``: the ``dsg`` command."""

import sys

from dsg_env.cli import main

sys.exit(main())
