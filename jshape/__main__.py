"""``python -m jshape``: the same as the ``jshape`` console script (:func:`jshape.cli.main`)."""
import sys

from .cli import main

sys.exit(main())
