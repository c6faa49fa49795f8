"""rl-zoo3's train with our algorithms registered and ``hyperparams/`` as the default configuration.

    sb3-softcon train --algo softcon --env Hopper-v5
    sb3-softcon train --algo softcon --env Hopper-v5 -optimize --n-trials 50 \\
        --storage sqlite:///softcon.db --study-name hopper

Every flag is rl-zoo3's (``sb3-softcon train --help``).
"""

from rl_zoo3.train import train

from sb3_softconstraint.zoo.registration import run_zoo_entry_point


def main() -> None:
    run_zoo_entry_point(train)


if __name__ == "__main__":
    main()
