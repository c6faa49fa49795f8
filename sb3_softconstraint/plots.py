"""``python -m sb3_softconstraint.plots``, kept for existing commands: the same as ``sb3-softcon plots``
(:mod:`sb3_softconstraint.zoo.plots`)."""

from sb3_softconstraint.zoo.plots import main

if __name__ == "__main__":
    main()
