"""``python -m sb3_softconstraint.diagnostics``, kept for existing commands: the same as ``sb3-softcon diagnostics``
(:mod:`sb3_softconstraint.tools.diagnostics`)."""

from sb3_softconstraint.tools.diagnostics import main

if __name__ == "__main__":
    main()
