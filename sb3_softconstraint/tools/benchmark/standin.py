"""A stand-in for rl-zoo3's training, for the harness's own tests: ``SB3_SOFTCON_BENCHMARK_STANDIN=SECONDS``.

Takes the zoo's arguments, imports nothing heavier than NumPy, and writes in SECONDS what a real run's folder has
(``train.log`` with SB3's ``total_timesteps`` / ``time_elapsed`` lines, ``progress.csv`` in ``$SB3_LOGDIR``, a
monitor file, ``evaluations.npz``) plus ``standin_final.json``, the final evaluation, all drawn from a seed of
(algorithm, task, seed, budget, params): the same run gives the same numbers on any machine. A ``-params`` entry
``standin_fail:1`` makes it exit with an error. Run as a file (``python standin.py``), not as a module: the
package's imports (torch) would dominate a tiny run.
"""

import argparse
import json
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

STEPS_PER_EPISODE = 50


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("-n", type=int, required=True)
    parser.add_argument("-f", required=True)
    parser.add_argument("--eval-freq", type=int, required=True)
    parser.add_argument("-params", nargs="*", default=[])
    args, _ = parser.parse_known_args(argv)
    if any(item.startswith("standin_fail:") for item in args.params):
        sys.exit("stand-in run asked to fail (-params standin_fail)")
    seconds = float(os.environ.get("SB3_SOFTCON_BENCHMARK_STANDIN", "1"))
    rng = np.random.default_rng(zlib.crc32(f"{args.algo} {args.env} {args.seed} {args.n} {sorted(args.params)}".encode()))
    folder = Path(args.f) / args.algo / f"{args.env}_1"
    folder.mkdir(parents=True, exist_ok=True)
    start = time.time()
    monitor = folder / "0.monitor.csv"
    monitor.write_text(json.dumps({"t_start": start, "env_id": args.env}).join(["#", "\nr,l,t\n"]))
    chunks = 10
    for chunk in range(1, chunks + 1):
        time.sleep(seconds / chunks)
        steps = args.n * chunk // chunks
        with open(monitor, "a") as file:
            file.write(f"{rng.normal():.6f},{STEPS_PER_EPISODE},{time.time() - start:.6f}\n")
        print(f"|    time_elapsed    | {time.time() - start:.0f} |\n|    total_timesteps | {steps} |", flush=True)
        if os.environ.get("SB3_LOGDIR"):  # what the ProgressCSV callback writes there
            progress = Path(os.environ["SB3_LOGDIR"]) / "progress.csv"
            header = "" if progress.exists() else "time/total_timesteps,time/time_elapsed\n"
            with open(progress, "a") as file:
                file.write(f"{header}{steps},{time.time() - start:.3f}\n")
    timesteps = np.arange(args.eval_freq, args.n + 1, args.eval_freq)
    lengths = np.full((len(timesteps), 2), STEPS_PER_EPISODE)
    np.savez(folder / "evaluations.npz", timesteps=timesteps, results=rng.normal(size=(len(timesteps), 2)), ep_lengths=lengths)
    returns = rng.normal(1000.0, 100.0, size=3).round(6)
    final = {"mean": float(returns.mean()), "std": float(returns.std()), "returns": returns.tolist(), "lengths": [1000] * 3}
    (folder / "standin_final.json").write_text(json.dumps(final))
    print(f"Saving to {folder}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
