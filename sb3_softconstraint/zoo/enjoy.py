"""rl-zoo3's enjoy with our algorithms registered; it prints the tasks' original dense returns.

    sb3-softcon enjoy --algo softcon --env Hopper-v5 -f logs/ --no-render -n 5000

rl-zoo3's enjoy sums the rewards its VecEnv returns; the sparse wrapper is told (through
``SB3_SOFTCONSTRAINT_DENSE_REWARD=1``) to hand out the dense reward, so "Episode Reward" is the dense
return. The policy's inputs are unchanged: rewards are not observed.
"""

import os

from rl_zoo3.enjoy import enjoy

from sb3_softconstraint.envs import DENSE_REWARD_ENV_VAR
from sb3_softconstraint.zoo.registration import run_zoo_entry_point


def main() -> None:
    os.environ[DENSE_REWARD_ENV_VAR] = "1"
    run_zoo_entry_point(enjoy, add_conf_file=False)


if __name__ == "__main__":
    main()
