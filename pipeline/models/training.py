"""What both Lightning trainings share so that a resumed training equals an uninterrupted one.

Lightning's checkpoint restores weights, optimiser and loop counters but not the random
streams: dropout and z ~ q(z|x) would draw from wherever the global generator happens to be
after a resume. Reseeding it from (seed, epoch) when every epoch starts, with the shuffle order
drawn the same way (`pipeline.data.datamodule.EpochSampler`), makes epoch k the same whether or
not the process was stopped before it.
"""

from __future__ import annotations

import lightning as L
import torch

from pipeline.seeding import derive_seed


class EpochSeed(L.Callback):
    """Reseeds torch's global generator from (seed, epoch) when each training epoch starts."""

    def __init__(self, seed: int):
        self.seed = seed

    def on_train_epoch_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        torch.manual_seed(derive_seed(self.seed, "epoch", trainer.current_epoch))
