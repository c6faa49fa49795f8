"""``python -m sb3_softconstraint.envs.calibrate``, kept for existing commands: the same as ``sb3-softcon calibrate``
(:mod:`sb3_softconstraint.tools.calibrate`)."""

from sb3_softconstraint.tools.calibrate import main

if __name__ == "__main__":
    main()
