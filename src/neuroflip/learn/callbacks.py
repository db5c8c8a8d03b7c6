"""Training callbacks: how long the model waits for data, and throughput."""

from __future__ import annotations

import time

import lightning as L


class DataWaitTimer(L.Callback):
    """Splits each training step into waiting for the batch and computing on it.

    Logs ``perf/data_wait_frac`` (wait / (wait + compute)) and
    ``perf/samples_per_s`` (FLUID-cell samples per second of step time) per epoch; under
    DDP each rank times its own steps and the logged values are the ranks' means.
    """

    def __init__(self):
        self.wait = self.compute = 0.0
        self.samples = 0
        self._t_end = None
        self._t_start = None
        self.history = []

    def on_train_epoch_start(self, trainer, pl_module):
        self.wait = self.compute = 0.0
        self.samples = 0
        self._t_end = time.perf_counter()

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        now = time.perf_counter()
        if self._t_end is not None:
            self.wait += now - self._t_end
        self._t_start = now

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        now = time.perf_counter()
        self.compute += now - self._t_start
        self.samples += int(batch["p"].shape[0])
        self._t_end = now

    def on_train_epoch_end(self, trainer, pl_module):
        total = self.wait + self.compute
        if total <= 0:
            return
        stats = {"perf/data_wait_frac": self.wait / total,
                 "perf/samples_per_s": self.samples / total,
                 "perf/epoch_train_s": total}
        self.history.append(stats)
        pl_module.log_dict(stats, on_epoch=True, sync_dist=True)  # under DDP: per-rank mean
