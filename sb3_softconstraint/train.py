"""``python -m sb3_softconstraint.train``, kept for existing commands: the same as ``sb3-softcon train``
(:mod:`sb3_softconstraint.zoo.train`)."""

from sb3_softconstraint.zoo.train import main

if __name__ == "__main__":
    main()
