"""rl-zoo3's record_video with our algorithms registered (headless: ``MUJOCO_GL=egl``).

MUJOCO_GL=egl sb3-softcon record-video --algo softcon --env Hopper-v5 -f logs/ -n 1000
"""

import os
import runpy

import torch as th

from sb3_softconstraint.envs import DENSE_REWARD_ENV_VAR
from sb3_softconstraint.zoo.registration import run_zoo_entry_point


def main() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ[DENSE_REWARD_ENV_VAR] = "1"
    th.set_num_threads(1)  # its CLI has no --num-threads
    # rl-zoo3's record_video is a script without a function: run it as __main__ once the algos are registered.
    run_zoo_entry_point(
        lambda: runpy.run_module("rl_zoo3.record_video", run_name="__main__"), add_conf_file=False, add_num_threads=False
    )


if __name__ == "__main__":
    main()
