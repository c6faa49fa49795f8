"""rl-zoo3 integration: registration of our algorithms, their Optuna samplers, and the train / enjoy / record_video /
plots launchers (``sb3-softcon train|enjoy|record-video|plots``)."""

from sb3_softconstraint.zoo.registration import ALGORITHMS, register, run_zoo_entry_point

__all__ = ["ALGORITHMS", "register", "run_zoo_entry_point"]
