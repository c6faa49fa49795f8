"""``python -m sb3_softconstraint``: the quickstart, the same as ``sb3-softcon quickstart``."""

from sb3_softconstraint.tools.quickstart import main

main()
