"""``python -m sb3_softconstraint.record_video``, kept for existing commands: the same as ``sb3-softcon record-video``
(:mod:`sb3_softconstraint.zoo.record_video`)."""

from sb3_softconstraint.zoo.record_video import main

if __name__ == "__main__":
    main()
