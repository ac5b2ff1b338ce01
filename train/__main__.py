"""``python -m train``: see :mod:`train.cli`."""

from .cli import main

raise SystemExit(main())
