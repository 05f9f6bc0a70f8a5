"""``python -m charanim_usd`` is the ``charanim`` command."""

import sys

from charanim_usd.cli import main

sys.exit(main())
