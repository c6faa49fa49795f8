"""``python -m sb3_softconstraint.experts``, kept for existing commands: the same as ``sb3-softcon experts``
(:mod:`sb3_softconstraint.tools.experts`).

The shipped Ant-v5 demonstrator policies pickle their features extractor as ``sb3_softconstraint.experts.ObservationPrefix``:
this module keeps that name loadable.
"""

from sb3_softconstraint.common.policies import ObservationPrefix
from sb3_softconstraint.tools.experts import main

__all__ = ["ObservationPrefix", "main"]

if __name__ == "__main__":
    main()
