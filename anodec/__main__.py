"""``python -m anodec``: see :mod:`anodec.cli`."""

from .cli import main

raise SystemExit(main())
