"""Training curves as TensorBoard event files in ``<run>/tensorboard``: a scalar per record field and epoch.

An optional extra (``pip install -e '.[tensorboard]'``): the loop's own history in run.json is the record;
these files are for watching runs live and comparing them (``tensorboard --logdir runs``).
"""

from __future__ import annotations

from pathlib import Path

from pipeline.records.run import Epoch

CURVES = "tensorboard"  # the folder in a run folder
# run.json history field -> TensorBoard tag
TAGS = {"train_loss": "loss/train", "train_rollout_loss": "loss/train_rollout", "val_loss": "loss/val",
        "val_rollout_rmse": "val/rollout_q_rmse_rad", "lr": "optim/lr", "seconds": "time/seconds"}


class Curves:
    """Writes each epoch's record as scalars at step = epoch; a resumed run drops what came after its checkpoint."""

    def __init__(self, folder: Path, *, first_epoch: int = 0) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as err:
            raise ValueError("--tensorboard needs the tensorboard package: pip install -e '.[tensorboard]'") from err
        # purge_step: events from an interrupted run past its last checkpoint are superseded, not duplicated
        self._writer = SummaryWriter(log_dir=str(folder), purge_step=first_epoch or None)

    def add(self, record: Epoch) -> None:
        for key, tag in TAGS.items():
            value = getattr(record, key)
            if value is not None:
                self._writer.add_scalar(tag, float(value), int(record.epoch))
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
