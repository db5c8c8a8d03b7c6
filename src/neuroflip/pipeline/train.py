"""Training the pressure network from a train config: datamodule, LightningModule,
callbacks, logger and trainer as the config names them; one run, its metrics.json."""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import lightning as L
import torch
from omegaconf import DictConfig

from neuroflip.learn.data import NOISE_OF, FrameDataModule
from neuroflip.learn.features import VARIANTS
from neuroflip.learn.model import (
    ACTIVATIONS,
    LOSS_NORMS,
    LR_SCHEDULES,
    TARGETS,
    PressureModule,
    n_parameters,
)
from neuroflip.learn.units import UNITS

log = logging.getLogger("neuroflip.train")


class TrainConfigError(ValueError):
    pass


def check_resume(ckpt_path, features, model=None):
    """A checkpoint to resume must have the config's feature variant (input dimension)
    and network shape; the message names every key that differs."""
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    hp = ckpt.get("hyper_parameters", {})
    if hp.get("features") != features:
        raise TrainConfigError(
            f"ckpt_path={ckpt_path}: trained with features={hp.get('features')} "
            f"(dim {VARIANTS.get(hp.get('features'), '?')}), the config asks for "
            f"features={features} (dim {VARIANTS[features]})")
    want = {f"model.{k}": model.get(k) for k in ("layers", "width_mult", "activation")} \
        if model is not None else {}
    diff = [f"{k}={hp.get(k.split('.', 1)[1])!r} in the checkpoint, {v!r} in the config"
            for k, v in want.items() if hp.get(k.split(".", 1)[1]) != v]
    if diff:
        raise TrainConfigError(f"ckpt_path={ckpt_path}: the network differs: " + "; ".join(diff))


def train(cfg: DictConfig, run_dir: Path) -> dict:
    """Fit (and test) one network; returns its hparams, metrics and checkpoints."""
    from hydra.utils import instantiate  # the config's _target_ objects

    L.seed_everything(int(cfg.seed), workers=True)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    variant = cfg.features.name
    if variant not in VARIANTS:
        raise TrainConfigError(f"features.name={variant!r}: one of {sorted(VARIANTS)}")
    if cfg.model.activation not in ACTIVATIONS:  # before the dataset is read
        raise TrainConfigError(f"model.activation={cfg.model.activation!r}: one of "
                               f"{sorted(ACTIVATIONS)}")
    if cfg.ckpt_path:
        check_resume(cfg.ckpt_path, variant, cfg.model)
    units = cfg.model.get("units", "p_hat")
    if units not in UNITS:
        raise TrainConfigError(f"model.units={units!r}: one of {list(UNITS)}")
    schedule = cfg.model.get("lr_schedule", "constant")
    if schedule not in LR_SCHEDULES:
        raise TrainConfigError(f"model.lr_schedule={schedule!r}: one of {list(LR_SCHEDULES)}")
    target = cfg.model.get("target", "p")
    if target not in TARGETS:
        raise TrainConfigError(f"model.target={target!r}: one of {list(TARGETS)}")
    if target == "local" and variant != "beta2r":
        raise TrainConfigError(f"model.target=local reads beta2r's residual columns: "
                               f"features=beta2r, not {variant}")
    loss_norm = cfg.loss.get("normalize", "none")
    if loss_norm not in LOSS_NORMS:
        raise TrainConfigError(f"loss.normalize={loss_norm!r}: one of {list(LOSS_NORMS)}")
    w_v = float(cfg.loss.get("w_v", 0.0))
    if not w_v >= 0:
        raise TrainConfigError(f"loss.w_v={w_v}: a number >= 0")
    noise = float(cfg.data.get("p_prev_noise", 0.0))
    if not noise >= 0:
        raise TrainConfigError(f"data.p_prev_noise={noise}: a number >= 0")
    noise_of = cfg.data.get("p_prev_noise_of", "p")
    if noise_of not in NOISE_OF:
        raise TrainConfigError(f"data.p_prev_noise_of={noise_of!r}: one of {list(NOISE_OF)}")
    train_sims = cfg.data.get("train_sims")
    if train_sims is not None and not (isinstance(train_sims, int) and train_sims >= 1):
        raise TrainConfigError(f"data.train_sims={train_sims!r}: null or an integer >= 1")
    dm = FrameDataModule(cfg.data.path, variant, cfg.data.batch_frames, cfg.data.num_workers,
                         cfg.data.stats_frames, units=units, p_prev_noise=noise,
                         train_sims=train_sims, target=target, noise_of=noise_of)
    dm.setup()
    mean, std, p_scale = dm.stats
    module = PressureModule(features=variant, activation=cfg.model.activation,
                            layers=cfg.model.layers, width_mult=cfg.model.width_mult,
                            w=float(cfg.loss.w), lr=float(cfg.model.lr),
                            weight_decay=float(cfg.model.weight_decay),
                            feat_mean=mean, feat_std=std, p_scale=p_scale, units=units,
                            lr_schedule=schedule,
                            lr_min_ratio=float(cfg.model.get("lr_min_ratio", 0.01)),
                            loss_norm=loss_norm, w_v=w_v, target=target)
    log.info("features=%s (dim %d), activation=%s, w=%g: %d parameters; %d/%d/%d frames, "
             "%d training simulations, %d training samples", variant, VARIANTS[variant],
             cfg.model.activation, cfg.loss.w, n_parameters(module.net),
             len(dm.splits["train"]), len(dm.splits["val"]), len(dm.splits["test"]),
             len(dm.splits["train"].sims), dm.train_samples)
    callbacks = [instantiate(c) for c in cfg.callbacks.values()]
    logger = instantiate(cfg.logger)
    trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=logger,
                          default_root_dir=str(run_dir))
    trainer.fit(module, datamodule=dm, ckpt_path=cfg.ckpt_path)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    ckpt_cb = next((c for c in callbacks if isinstance(c, L.pytorch.callbacks.ModelCheckpoint)),
                   None)
    best = ckpt_cb.best_model_path if ckpt_cb and ckpt_cb.best_model_path else None
    if cfg.test and len(dm.splits["test"]):
        res = trainer.test(module, datamodule=dm, ckpt_path=best or None, verbose=False)
        metrics.update({k: float(v) for k, v in (res[0] if res else {}).items()})
    timer = next((c for c in callbacks if type(c).__name__ == "DataWaitTimer"), None)
    if timer and timer.history:
        metrics["perf/data_wait_frac_mean"] = sum(h["perf/data_wait_frac"] for h in
                                                  timer.history) / len(timer.history)
    hp = {"features": variant, "w": float(cfg.loss.w), "activation": cfg.model.activation,
          "layers": int(cfg.model.layers), "lr": float(cfg.model.lr), "seed": int(cfg.seed),
          "units": units, "lr_schedule": schedule, "p_prev_noise": noise,
          "p_prev_noise_of": noise_of,
          "loss_norm": loss_norm, "w_v": w_v, "target": target,
          "parameters": n_parameters(module.net), "train_sims": len(dm.splits["train"].sims),
          "train_samples": dm.train_samples}
    final = {f"hp/{k.replace('/', '_')}": metrics[k] for k in
             ("val/loss", "val/rel_residual", "test/loss", "test/rel_residual", "test/L_p",
              "test/L_d") if k in metrics}
    logger.log_hyperparams(hp, metrics=final)
    logger.finalize("success")
    out = {"hparams": hp, "metrics": metrics, "best_checkpoint": best,
           "last_checkpoint": str(Path(ckpt_cb.dirpath) / "last.ckpt") if ckpt_cb else None}
    if trainer.is_global_zero:  # under DDP every rank gets here; one writes
        (run_dir / "metrics.json").write_text(json.dumps(out, indent=2))
    log.info("val/loss %.4g, test/rel_residual %s -> %s", metrics.get("val/loss", math.nan),
             metrics.get("test/rel_residual"), run_dir)
    return out
