"""What one run of a benchmark grid is, and where its files go: the layer every other module of the grid stands on."""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class RunSpec:
    """One (algorithm, task, seed, variant) run; ``params`` are hyperparameter overrides (``-params``)."""

    algo: str
    env: str
    seed: int
    budget: int
    variant: str = "default"
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        return f"{self.algo}__{self.env}__{self.variant}__s{self.seed}__{self.budget}"


def final_eval_path(out: Path, spec: RunSpec) -> Path:
    """The run's ``final_eval.json`` in ``<out>/runs/<run id>/``: a readable one marks the run finished."""
    return out / "runs" / spec.run_id / "final_eval.json"


def zoo_run_folder(folder: Path, spec: RunSpec) -> Path:
    """Where rl-zoo3 puts the run's logs and model inside the run's folder."""
    return folder / spec.algo / f"{spec.env}_1"
