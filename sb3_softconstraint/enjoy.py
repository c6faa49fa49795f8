"""``python -m sb3_softconstraint.enjoy``, kept for existing commands: the same as ``sb3-softcon enjoy``
(:mod:`sb3_softconstraint.zoo.enjoy`)."""

from sb3_softconstraint.zoo.enjoy import main

if __name__ == "__main__":
    main()
