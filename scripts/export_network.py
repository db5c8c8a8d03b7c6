"""Strip a training checkpoint to what the in-the-loop solver needs (weights, normalisation
buffers, hyperparameters) and write it where the package looks for its shipped network.

    python scripts/export_network.py RUN_DIR/checkpoints/last.ckpt [OUT.ckpt]

OUT defaults to src/neuroflip/assets/nn_default.ckpt.
"""

import sys
from pathlib import Path

import torch

src = Path(sys.argv[1])
dst = Path(sys.argv[2]) if len(sys.argv) > 2 else (
    Path(__file__).resolve().parent.parent / "src" / "neuroflip" / "assets" / "nn_default.ckpt")
ck = torch.load(src, map_location="cpu", weights_only=False)
out = {"state_dict": ck["state_dict"], "hyper_parameters": dict(ck["hyper_parameters"]),
       "pytorch-lightning_version": ck.get("pytorch-lightning_version"), "source": str(src),
       "epoch": ck.get("epoch")}
torch.save(out, dst)
print(f"wrote {dst} ({dst.stat().st_size} bytes) from {src}: {out['hyper_parameters']}")
