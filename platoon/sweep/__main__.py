"""``python -m platoon.sweep --child``: one run of a sweep (internal; the request on stdin)."""

import sys

from platoon.sweep.worker import main

sys.exit(main())
