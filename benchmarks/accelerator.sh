#!/usr/bin/env bash
# The accelerator check: on a machine with a GPU, time faithful training and the fused
# sweep program on the GPU and, on the same machine, the sweep program on its CPU.
#
#   bash benchmarks/accelerator.sh OUT     # from the repository root; results into OUT
#
# OUT gets train_step.{json,md} and train_step_sonar.{json,md} (vmap on 1 device,
# against the NumPy reference), sweep_gpu.{json,md} and sweep_cpu.{json,md} (the fused
# grid-world sweep program alone, 540 experiments, 200 passes, best of 2 runs). Each file
# names the machine, the device kind and the commit. On a machine without an accelerator
# the first three run on the CPU.
set -euo pipefail
out="${1:?usage: bash benchmarks/accelerator.sh OUT}"
mkdir -p "$out"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
python3 -c 'import jax; print("devices:", jax.devices(), jax.devices()[0].device_kind)'
python3 benchmarks/train_step.py --strategies vmap --out "$out"
python3 benchmarks/train_step.py --world sonar --strategies vmap --out "$out"
sweep=(benchmarks/sweep.py --fused-only --seeds 30 --passes 200 --repeats 2)
python3 "${sweep[@]}" --name sweep_gpu --out "$out"
JAX_PLATFORMS=cpu python3 "${sweep[@]}" --name sweep_cpu --out "$out"
