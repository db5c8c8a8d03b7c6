"""The per-cell MLP and the LightningModule that trains it with L_p + w * L_d."""

from __future__ import annotations

import lightning as L
import torch
from torch import nn

from neuroflip.learn.features import VARIANTS, check_variant
from neuroflip.learn.operator import apply_L
from neuroflip.learn.units import UNITS

LR_SCHEDULES = ("constant", "cosine")

ACTIVATIONS = {"relu": nn.ReLU, "linear": nn.Identity, "tanh": nn.Tanh, "gelu": nn.GELU,
               "silu": nn.SiLU, "elu": nn.ELU, "leaky_relu": nn.LeakyReLU}


TARGETS = ("p", "delta", "local")
# target=local reads beta2r's residual columns, scaled per cell, and its geometry: the
# SOLID flags O_1..O_6, phi_0..phi_6 and the diagonal (learn/features.py's order)
LOCAL_R = slice(28, 35)
LOCAL_GEOMETRY = [3, 6, 9, 12, 15, 18, 20, 21, 22, 23, 24, 25, 26, 35]
LOCAL_DIM = 7 + len(LOCAL_GEOMETRY)
LOCAL_FLOOR = 1e-12


def local_inputs(x):
    """(inputs, scale) of ``target=local`` from beta2r features (float32 tensor, network
    units): the residual at the cell and its six neighbours divided by its rms over those
    seven cells (the scale), then the geometry columns."""
    r = x[:, LOCAL_R]
    scale = r.pow(2).mean(dim=1).sqrt() + LOCAL_FLOOR
    return torch.cat([r / scale[:, None], x[:, LOCAL_GEOMETRY]], dim=1), scale


class PressureMLP(nn.Module):
    """input = feature dim, ``layers`` hidden layers of ``width_mult`` x input, 1 output.

    Carries its own normalisation (feature mean/std from the training split, target
    scale), so a checkpoint is all the in-the-loop solver needs. Output: p_hat (in the
    network's units).

    ``target="delta"``: the layers predict the change of p_prev, which is added back
    (feature column 0, p_prev at the cell, in the same units): the output is still the
    pressure, so the losses and the loop are unchanged, but the error now scales with
    the change of the step rather than with the pressure itself. A liquid at rest keeps
    the p_prev that solves its system (the paper's p_hat of a deep tank is large, its
    d_hat small: a relative error of the pressure there is a large residual).

    ``target="local"`` (beta2r only): the change is the local residual's scale times what
    the layers make of the residual's shape (divided by that scale) and the geometry, and
    p_prev added back: positively homogeneous in the residual, like a step of an
    iterative solver, so a cell whose residual is 200x the training's (measured: the
    first network step of ball_hits_surface) is not an extrapolation; the layers never
    see the pressure's level (p_prev, d_hat), only the residual's pattern.
    """

    def __init__(self, dim, activation="relu", layers=4, width_mult=2, feat_mean=None,
                 feat_std=None, p_scale=1.0, target="p"):
        super().__init__()
        if target not in TARGETS:
            raise ValueError(f"model.target={target!r}: one of {list(TARGETS)}")
        self.skip = target in ("delta", "local")
        self.local = target == "local"
        if self.local:
            if dim != VARIANTS["beta2r"]:
                raise ValueError(f"model.target=local reads beta2r's residual columns: "
                                 f"features=beta2r (dim {VARIANTS['beta2r']}), not dim {dim}")
            dim = LOCAL_DIM
        if activation not in ACTIVATIONS:
            raise ValueError(f"model.activation={activation!r}: one of {sorted(ACTIVATIONS)}")
        width = int(width_mult * dim)
        mods, d = [], dim
        for _ in range(layers):
            mods += [nn.Linear(d, width), ACTIVATIONS[activation]()]
            d = width
        mods.append(nn.Linear(d, 1))
        self.net = nn.Sequential(*mods)
        mean = torch.zeros(dim) if feat_mean is None else torch.as_tensor(feat_mean).float()
        std = torch.ones(dim) if feat_std is None else torch.as_tensor(feat_std).float()
        self.register_buffer("feat_mean", mean)
        self.register_buffer("feat_std", std)
        self.register_buffer("p_scale", torch.tensor(float(p_scale)))

    def forward(self, x):
        if self.local:
            inp, scale = local_inputs(x)
            out = self.net((inp - self.feat_mean) / self.feat_std).squeeze(-1) * self.p_scale
            return out * scale + x[:, 0]
        out = self.net((x - self.feat_mean) / self.feat_std).squeeze(-1) * self.p_scale
        return out + x[:, 0] if self.skip else out


def n_parameters(module):
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


LOSS_NORMS = ("none", "frame")


def frame_losses(pred, batch, norm="none"):
    """Per-cell L_p, L_d, per-frame relative residual and per-frame volume term of the
    predicted pressure.

    The volume term of a frame is (sum of its residual)^2 / its cell count: the summed
    residual of a FLUID region that touches AIR is the net flux the prediction adds
    through its surface (a closed region's is zero for any prediction), so this is the
    frame's net volume error, as a per-cell square like L_d (iid errors give about L_d,
    a bias b of every cell n b^2). It is summed over the whole frame, not region by
    region, so regions' errors of opposite sign cancel.

    ``norm="frame"``: each cell's L_p divided by its frame's mean squared target and its
    L_d (and the frame's volume term) by the frame's mean squared d_hat, so that every
    frame weighs by its relative errors, whatever its scale (the relative residual
    squared is then L_d's frame mean).
    """
    lp = (batch["p"] - pred) ** 2
    r = batch["div"] - apply_L(pred, batch["nbr"], batch["diag"])
    ld = r ** 2
    f = batch["frame"]
    nf = int(f.max()) + 1
    rr = torch.zeros(nf, dtype=pred.dtype).index_add_(0, f, ld.detach())
    dd = torch.zeros(nf, dtype=pred.dtype).index_add_(0, f, batch["div"] ** 2)
    rel = torch.sqrt(rr / dd.clamp(min=1e-30))
    cnt = torch.zeros(nf, dtype=pred.dtype).index_add_(0, f, torch.ones_like(pred))
    rs = torch.zeros(nf, dtype=pred.dtype).index_add_(0, f, r)
    lv = rs ** 2 / cnt.clamp(min=1.0)
    if norm == "frame":
        pp = torch.zeros(nf, dtype=pred.dtype).index_add_(0, f, batch["p"] ** 2)
        lp = lp / (pp / cnt).clamp(min=1e-30)[f]
        ld = ld / (dd / cnt).clamp(min=1e-30)[f]
        lv = lv / (dd / cnt).clamp(min=1e-30)
    elif norm != "none":
        raise ValueError(f"loss.normalize={norm!r}: one of {list(LOSS_NORMS)}")
    return lp, ld, rel, lv


class PressureModule(L.LightningModule):
    """loss = mean over FLUID cells of L_p + w * L_d (the paper's Eq. 9, as a mean), plus
    ``w_v`` times the volume term of :func:`frame_losses` (0, the paper, leaves it out)."""

    def __init__(self, features="beta2", activation="relu", layers=4, width_mult=2, w=1.0,
                 lr=1e-3, weight_decay=0.0, feat_mean=None, feat_std=None, p_scale=1.0,
                 units="p_hat", lr_schedule="constant", lr_min_ratio=0.01, loss_norm="none",
                 w_v=0.0, target="p"):
        super().__init__()
        if not float(w_v) >= 0:
            raise ValueError(f"loss.w_v={w_v!r}: a number >= 0")
        if loss_norm not in LOSS_NORMS:
            raise ValueError(f"loss.normalize={loss_norm!r}: one of {list(LOSS_NORMS)}")
        check_variant(features)
        if units not in UNITS:
            raise ValueError(f"units={units!r}: one of {list(UNITS)}")
        if lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"model.lr_schedule={lr_schedule!r}: one of {list(LR_SCHEDULES)}")
        self.save_hyperparameters(ignore=["feat_mean", "feat_std", "p_scale"])
        self.net = PressureMLP(VARIANTS[features], activation, layers, width_mult, feat_mean,
                               feat_std, p_scale, target)

    def forward(self, x):
        return self.net(x)

    def model_step(self, batch, stage):
        pred = self(batch["x"])
        lp, ld, rel, lv = frame_losses(pred, batch, self.hparams.get("loss_norm", "none"))
        l_p, l_d = lp.mean(), ld.mean()
        # the volume term weighs each frame by its cells, like L_p and L_d
        l_v = lv.sum() / len(pred)
        loss = l_p + self.hparams.w * l_d
        w_v = float(self.hparams.get("w_v", 0.0))
        if w_v:
            loss = loss + w_v * l_v
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{stage} loss is {loss.item()} on frame(s) "
                                     f"{', '.join(batch['names'])}")
        bs = len(batch["names"])
        on_step = stage == "train"
        # sync_dist: under DDP every rank logs (and ModelCheckpoint monitors) the mean over
        # all ranks' frames; in one process it is a no-op
        kw = {"on_epoch": True, "batch_size": bs, "sync_dist": True}
        self.log(f"{stage}/L_p", l_p, on_step=on_step, **kw)
        self.log(f"{stage}/L_d", l_d, on_step=on_step, **kw)
        self.log(f"{stage}/L_v", l_v, on_step=on_step, **kw)
        self.log(f"{stage}/loss", loss, on_step=on_step, prog_bar=True, **kw)
        self.log(f"{stage}/rel_residual", rel.mean(), on_step=False, prog_bar=stage != "train",
                 **kw)
        return loss

    def training_step(self, batch, _):
        return self.model_step(batch, "train")

    def validation_step(self, batch, _):
        return self.model_step(batch, "val")

    def test_step(self, batch, _):
        return self.model_step(batch, "test")

    def configure_optimizers(self):
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr,
                               weight_decay=self.hparams.weight_decay)
        if self.hparams.get("lr_schedule", "constant") == "constant":
            return opt
        # cosine from lr to lr * lr_min_ratio over the run's epochs, stepped per epoch
        epochs = max(1, int(getattr(self.trainer, "max_epochs", None) or 1))
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=epochs, eta_min=self.hparams.lr * self.hparams.lr_min_ratio)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}


def load_pressure_module(path, map_location="cpu") -> PressureModule:
    """A trained module from a checkpoint; clear errors for missing or corrupt files."""
    import os

    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path}: no such file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
        hp = ckpt["hyper_parameters"]
        m = PressureModule(**{k: v for k, v in hp.items() if k in (
            "features", "activation", "layers", "width_mult", "w", "lr", "weight_decay",
            "units", "lr_schedule", "lr_min_ratio", "loss_norm", "w_v", "target")})
        m.load_state_dict(ckpt["state_dict"])
    except Exception as e:  # torch raises many types for a damaged file
        raise ValueError(f"checkpoint {path}: unreadable ({type(e).__name__}: {e})") from None
    m.eval()
    return m


__all__ = ["PressureMLP", "TARGETS", "local_inputs", "PressureModule", "n_parameters",
           "frame_losses", "LOSS_NORMS", "load_pressure_module", "ACTIVATIONS"]
