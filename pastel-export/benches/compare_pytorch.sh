#!/usr/bin/env bash
# burn's training step against the PyTorch reference (train_step.py), side by side on this
# machine: both at batch 64, both over STEPS timed steps (default 20) after one warm-up step, run
# one after the other (never at once: they would share the cores). Prints both tables, then the
# time per step of burn over PyTorch's per model (> 1: burn is slower).
#
#     pastel-export/benches/compare_pytorch.sh [STEPS] [THREADS]
#
# PASTEL_TORCH_PYTHON: the Python with torch (default /work/venv-torch/bin/python; see
# train_step.py's docstring for the install). THREADS (default 2): PyTorch's --threads, and
# RAYON_NUM_THREADS for burn's flex backend, which uses rayon's pool.
# burn's bench builds in release first (minutes, not timed) and also times one closed-loop
# evaluation per model (its last column), which the ratio leaves out.
set -euo pipefail

steps="${1:-20}"
threads="${2:-2}"
for value in "$steps" "$threads"; do
    [[ "$value" =~ ^[1-9][0-9]{0,5}$ ]] || {
        echo "compare_pytorch.sh: STEPS and THREADS are whole numbers from 1 to 999999, not '$value'" >&2
        exit 2
    }
done
python="${PASTEL_TORCH_PYTHON:-/work/venv-torch/bin/python}"
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here/../.."

"$python" -c 'import torch' || {
    echo "compare_pytorch.sh: $python cannot import torch (set PASTEL_TORCH_PYTHON)" >&2
    exit 1
}

burn_out="$(mktemp)"
torch_out="$(mktemp)"
trap 'rm -f "$burn_out" "$torch_out"' EXIT

echo "## burn (cargo bench -p pastel-export --bench train_step -- $steps)"
RAYON_NUM_THREADS="$threads" \
    cargo bench -p pastel-export --bench train_step -- "$steps" | tee "$burn_out"
echo
echo "## PyTorch (train_step.py --threads $threads --steps $steps --model both)"
"$python" "$here/train_step.py" --threads "$threads" --steps "$steps" --model both | tee "$torch_out"
echo

# Rows `| MODEL | parameters | tokens | steps/s | ... |`: field 5 when split on `|`.
awk -F'|' '
    function trim(s) { gsub(/^[ \t]+|[ \t]+$/, "", s); return s }
    FNR == 1 { file++ }
    trim($2) == "PASTEL" || trim($2) == "PACT" {
        m = trim($2); rate = trim($5) + 0
        if (file == 1) burn[m] = rate; else torch[m] = rate
        if (file == 1) order[++n] = m
    }
    END {
        print "| model | burn steps/s | PyTorch steps/s | burn s/step | PyTorch s/step | time per step, burn / PyTorch |"
        print "|---|---|---|---|---|---|"
        for (i = 1; i <= n; i++) {
            m = order[i]
            if (!(m in torch) || burn[m] <= 0 || torch[m] <= 0) { bad = 1; continue }
            printf "| %s | %.2f | %.2f | %.3f | %.3f | %.2f |\n", m, burn[m], torch[m],
                1 / burn[m], 1 / torch[m], torch[m] / burn[m]
        }
        if (n == 0 || bad) { print "compare_pytorch.sh: could not read both tables" > "/dev/stderr"; exit 1 }
    }
' "$burn_out" "$torch_out"
