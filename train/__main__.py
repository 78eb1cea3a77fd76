"""``python -m train --algo ppo|sac --env ID ...``: see :mod:`train.cli`."""

from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
