#!/usr/bin/env bash
# The network's GPU figures, for a machine with a CUDA GPU: task=nn_speed (fp32 and bf16) and
# Table 1's NN column with the network on the GPU (the simulator and PCG stay on the CPU, as
# everywhere). Writes outputs/bench/gpu_*; prints every target line; no test depends on it.
#   bash scripts/gpu_figures.sh                 (a checkout set up by scripts/setup.sh with a CUDA torch)
#   PY=python3 bash scripts/gpu_figures.sh      (a machine whose own python3 holds a CUDA torch:
#                                                run from the repository root with PYTHONPATH=src and
#                                                hydra-core, omegaconf, pyamg and trimesh importable)
# Not yet run on a GPU: no session so far was lent one.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
"$PY" -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA device visible to torch ' + torch.__version__)"
"$PY" -c "import torch; print('GPU:', torch.cuda.get_device_name(0), '| torch', torch.__version__)"
for prec in fp32 bf16; do
  "$PY" -m neuroflip.apps.bench task=nn_speed nn.device=cuda nn.precision=$prec \
    hydra.run.dir=outputs/bench/gpu_nn_speed_$prec "$@"
done
"$PY" -m neuroflip.apps.bench task=table1 nn.device=cuda hydra.run.dir=outputs/bench/gpu_table1 "$@"
