"""rl-zoo3's plot scripts, saving their figures to files instead of showing them.

    sb3-softcon plots all_plots --save results/curve.png -- \\
        -a softcon -e InvertedDoublePendulum-v5 -f runs/zoo_idp --no-million
    sb3-softcon plots plot_train --save results/train.png -- \\
        -a softcon -e InvertedDoublePendulum-v5 -f runs/zoo_idp -w 20

rl-zoo3's ``plot_train``, ``all_plots`` and ``plot_from_file`` read our logs as they are (their algorithm
arguments are folder names, not ``ALGOS`` keys), but they end in ``plt.show()``: on a headless machine the
learning curves are lost (``plot_from_file -o`` saves only its bar plot, ``all_plots -o`` only a pickle). This
runs the script with ``plt.show`` replaced by saving every open figure: the only one to ``--save``, several to
``<stem>_<figure label><suffix>``. Everything after ``--`` goes to the script unchanged.
"""

import argparse
import importlib
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

#: the rl-zoo3 scripts this wraps (modules under ``rl_zoo3.plots``)
SCRIPTS = ("plot_train", "all_plots", "plot_from_file")


def figure_paths(save: Path, labels: list[str], taken: frozenset[Path] = frozenset()) -> list[Path]:
    """Where each open figure goes: ``save`` itself for a single figure (unless ``taken``), else one file per label."""
    if len(labels) == 1 and save not in taken:
        return [save]
    slugs = [re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_") or f"figure{index}" for index, label in enumerate(labels)]
    return [save.with_name(f"{save.stem}_{slug}{save.suffix}") for slug in slugs]


def figure_title(figure: Figure) -> str:
    """The figure's label, else the window title rl-zoo3 gave it (its rliable figures have only that)."""
    manager = figure.canvas.manager
    return figure.get_label() or (manager.get_window_title() if manager is not None else "")


def save_open_figures(save: Path, taken: frozenset[Path] = frozenset(), dpi: int = 120) -> list[Path]:
    """Save and close every open matplotlib figure, not over the ``taken`` files; returns the files written."""
    numbers = plt.get_fignums()
    paths = figure_paths(save, [figure_title(plt.figure(number)) for number in numbers], taken)
    save.parent.mkdir(parents=True, exist_ok=True)
    for number, path in zip(numbers, paths, strict=True):
        plt.figure(number).savefig(path, dpi=dpi, bbox_inches="tight")
        print(f"Saved {path}")
    plt.close("all")
    return paths


def run_script(script: str, save: Path, script_args: list[str]) -> list[Path]:
    """Run ``rl_zoo3.plots.<script>`` with ``script_args``, saving what it would show."""
    if script not in SCRIPTS:
        raise ValueError(f"script must be one of {SCRIPTS}, got {script!r}")
    written: list[Path] = []
    show = plt.show
    # plot_from_file shows twice (rliable figures, then the rest): the second batch must not overwrite the first.
    plt.show = lambda *args, **kwargs: written.extend(save_open_figures(save, frozenset(written)))  # type: ignore[assignment]
    argv = sys.argv
    sys.argv = [script, *script_args]
    try:
        # each script is a module with a function of its own name that parses sys.argv
        getattr(importlib.import_module(f"rl_zoo3.plots.{script}"), script)()
    finally:
        plt.show = show
        sys.argv = argv
    return written


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    split = argv.index("--") if "--" in argv else len(argv)
    parser = argparse.ArgumentParser(
        usage="sb3-softcon plots SCRIPT --save FILE -- SCRIPT_ARGS...",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("script", choices=SCRIPTS, help="rl-zoo3 plot script to run")
    parser.add_argument("--save", type=Path, required=True, help="image file (its suffix sets the format)")
    args = parser.parse_args(argv[:split])
    if not run_script(args.script, args.save, argv[split + 1 :]):
        sys.exit("the script drew no figure")


if __name__ == "__main__":
    main()
