"""``python -m deploy.container``: the container test (deploy/container/driver.py)."""

import sys

from deploy.container.driver import main

sys.exit(main())
