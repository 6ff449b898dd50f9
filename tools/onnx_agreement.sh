#!/usr/bin/env bash
# SAM on onnxruntime against PyTorch fp32 (issue #46): renders the scene, then tools/onnx_agreement.py.
# Usage: bash tools/onnx_agreement.sh [OUT_DIR]   (default /tmp/onnx_agreement; exports into ~/.cache/sam/onnx once)
set -euo pipefail
out=${1:-/tmp/onnx_agreement}
mkdir -p "$out"
[ -d "$out/scene" ] || samcli prepare synthetic-scene --out "$out/scene" --views 6 --seed 21 --textures procedural
python "$(dirname "$0")/onnx_agreement.py" --scene "$out/scene" --out "$out/agreement.json" | tee "$out/agreement.md"
