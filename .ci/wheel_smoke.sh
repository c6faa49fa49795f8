#!/usr/bin/env bash
# The package as a user gets it: build the wheel, install it (not editable) into a fresh venv, and from an empty
# folder run the README's commands: the quickstart on a tiny budget, train and enjoy through rl-zoo3, and a load of
# every shipped demo by its handle. Nothing here may read the checkout.
set -euo pipefail
checkout="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

python3 -m pip wheel --no-deps --quiet -w "$work/dist" "$checkout"
wheel="$(ls "$work"/dist/sb3_softconstraint-*.whl)"
python3 -m venv "$work/venv"
. "$work/venv/bin/activate"
pip install --quiet --upgrade pip
pip install --quiet torch==2.13.0
pip install --quiet "${wheel}[zoo]"

mkdir "$work/empty" && cd "$work/empty"
export MUJOCO_GL=egl MPLBACKEND=Agg
python - <<'PY'
import sb3_softconstraint, pathlib
here = pathlib.Path(sb3_softconstraint.__file__).resolve()
assert "site-packages" in here.parts, f"imported from {here}, not from the installed wheel"
from sb3_softconstraint.shipped import DEMO_KINDS, data_dir, shipped_tasks
from sb3_softconstraint import Demonstrations
assert "site-packages" in data_dir("demos").parts and "site-packages" in data_dir("hyperparams").parts
tasks = shipped_tasks()
assert len(tasks) == 6, tasks
for task in tasks:
    for kind in DEMO_KINDS:
        demos = Demonstrations.load(f"{task}/{kind}")
        assert len(demos) > 0 and demos.source == f"{task}/{kind}"
print(f"loaded {len(tasks) * len(DEMO_KINDS)} shipped demos by handle from the wheel")
PY
sb3-softcon quickstart --env Hopper-v5 --timesteps 2048 --n-envs 1 --eval-episodes 2 --log-dir quickstart
test -f quickstart/summary.json
sb3-softcon train --algo softcon --env Hopper-v5 -n 2048 -f logs --eval-freq -1
sb3-softcon enjoy --algo softcon --env Hopper-v5 -f logs --no-render -n 300
python -m sb3_softconstraint.zoo.train --algo ppo --env Hopper-v5 -n 2048 -f logs --eval-freq -1
echo "wheel smoke: passed"
