"""Callbacks that rl-zoo3's hyperparameter files name (``callback:``)."""

import os

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import CSVOutputFormat

#: the file SB3's CSV output writes
PROGRESS_FILE = "progress.csv"


class ProgressCSV(BaseCallback):
    """Write SB3's CSV output (``progress.csv``: every ``train/`` and ``rollout/`` value of each dump) beside the
    outputs the model's logger already has.

    rl-zoo3 configures SB3's logger for stdout (and tensorboard) only. The file goes into ``folder``, else into the
    logger's own folder: ``$SB3_LOGDIR`` (SB3's variable, which ``sb3-softcon benchmark`` sets to each run's
    folder), the tensorboard run folder, or SB3's temporary folder.

    :param folder: where ``progress.csv`` goes; None (default): the logger's folder
    :param verbose: verbosity level
    """

    def __init__(self, folder: str | None = None, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.folder = folder
        self._output: CSVOutputFormat | None = None

    def _init_callback(self) -> None:
        folder = self.folder or self.model.logger.get_dir()
        if folder is None:
            return
        os.makedirs(folder, exist_ok=True)
        self._output = CSVOutputFormat(os.path.join(folder, PROGRESS_FILE))
        self.model.logger.output_formats.append(self._output)

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if self._output is not None:
            self.model.logger.output_formats.remove(self._output)
            self._output.close()
            self._output = None
