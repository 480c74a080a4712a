"""``python -m meshlab_filters.cli`` runs the ``meshmark`` command line."""

import sys

from meshlab_filters.cli import main

sys.exit(main())
