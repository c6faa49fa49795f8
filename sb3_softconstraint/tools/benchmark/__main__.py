"""``python -m sb3_softconstraint.tools.benchmark``: the same as ``sb3-softcon benchmark``."""

from sb3_softconstraint.tools.benchmark import main

main()
