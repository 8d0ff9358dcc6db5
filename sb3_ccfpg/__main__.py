"""``python -m sb3_ccfpg train ...``: the same as the ``ccfpg`` command."""

from sb3_ccfpg.cli import main

main()
