"""``python -m sb3_softconstraint.throughput``, kept for existing commands: the same as ``sb3-softcon throughput``
(:mod:`sb3_softconstraint.tools.throughput`)."""

from sb3_softconstraint.tools.throughput import main

if __name__ == "__main__":
    main()
