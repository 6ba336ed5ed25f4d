"""``python -m usv_docking.fuzz``: see :mod:`usv_docking.fuzz`."""

import sys

from usv_docking.fuzz.core import main

sys.exit(main())
