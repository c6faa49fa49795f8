"""``python -m sb3_softconstraint.benchmark``, kept for existing commands: the same as ``sb3-softcon benchmark``
(:mod:`sb3_softconstraint.tools.benchmark`)."""

from sb3_softconstraint.tools.benchmark import main

if __name__ == "__main__":
    main()
