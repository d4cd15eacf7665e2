#!/usr/bin/env bash
# Step and preprocessing time of a scene of about 3,000 DOFs on the CPU and on the GPU (cuda,
# vulkan where taichi finds them), in one run; writes benchmarks/results/gpu/<kind>.json.
# Standalone on a fresh machine with the repository checked out:
#     benchmarks/gpu.sh [KIND] [extra bench_gpu.py options, e.g. --steps 30]
# KIND names the results file (default: the GPU's name from nvidia-smi).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
if ! "$PY" -m pip install -q .; then
    # a machine without network access: build with the setuptools already installed, use the installed dependencies
    echo "gpu.sh: pip install . failed; retrying without build isolation and dependencies" >&2
    "$PY" -m pip install -q --no-build-isolation --no-deps .
fi
KIND="${1:-}"
[ $# -gt 0 ] && shift
# run from outside the checkout so the installed package is the one imported
exec "$PY" "$PWD/benchmarks/bench_gpu.py" --kind "$KIND" "$@"
