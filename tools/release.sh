#!/usr/bin/env bash
# The steps that make a trained run the shipped model, in the model card's order
# (docs/model-card.md, "Remaking the shipped model"). Two steps, because a person sets
# qtg_runtime.feet.SPEED_BY_LENGTH between them from the sweep that the first prints:
#
#   tools/release.sh export RUN            # calibrate RUN/best.pt, export (with the data's
#                                          # licence), three-way check, foot-threshold sweep
#   tools/release.sh evaluate RUN OLD.npz  # the committed evaluations, the gate compared three
#                                          # ways, the 30-frame-only comparison, the probes
#                                          # and the speed against OLD.npz (the model before)
#
# RUN is a `qtg train --out` folder; OLD.npz a copy of the shipped weight file made before the
# first step overwrites it (e.g. `git show HEAD:qtg_runtime/models/qtg.npz > /tmp/old.npz`).
# Needs the cache of both archives at cache/both.npz (README, "Training"). Writes
# qtg_runtime/models/, results/, RUN/; prints what the notes quote (tools/release_figures.py).
set -euo pipefail
usage() { sed -n '2,15p' "$0" >&2; exit 2; }
[ $# -ge 2 ] || usage
STEP=$1 RUN=$2
[ -f "$RUN/best.pt" ] || { echo "release.sh: $RUN/best.pt: no such checkpoint (RUN is a qtg train --out folder)" >&2; exit 2; }
[ -f cache/both.npz ] || { echo "release.sh: cache/both.npz: no such cache (qtg prepare, README 'Training')" >&2; exit 2; }
LIC=$(python -c 'from qtg_export.dataset import LICENSE; print(LICENSE)')
ATTR=$(python -c 'from qtg_export.dataset import ATTRIBUTION; print(ATTRIBUTION)')
case $STEP in
  export)
    [ -f "$RUN/gated-best.pt" ] || qtg calibrate "$RUN/best.pt" --data cache/both.npz --out "$RUN/gated-best.pt" --quiet
    qtg export "$RUN/gated-best.pt" --npz qtg_runtime/models/qtg.npz --onnx qtg_runtime/models/qtg.onnx \
      --onnx-lengths 10,60 --data cache/both.npz --license "$LIC" --attribution "$ATTR"
    qtg check qtg_runtime/models/qtg.npz qtg_runtime/models/qtg.onnx --data cache/both.npz
    python benchmarks/feet_sweep.py --data cache/both.npz --lengths 10,20,30,45,60 --speeds 4,5,6,7,8
    echo "release.sh: set qtg_runtime.feet.SPEED_BY_LENGTH from the sweep (its comment has the rule), then: $0 evaluate $RUN OLD.npz"
    ;;
  evaluate)
    [ $# -eq 3 ] && [ -f "$3" ] || { echo "release.sh evaluate: name the model before as a weight file (OLD.npz)" >&2; exit 2; }
    OLD=$3
    # qtg evaluate prints its whole report; keep its last line (what it wrote; errors go to stderr)
    qtg evaluate --data cache/both.npz --out results/test --lengths 10,20,30,45,60 --stride 10 --split test --quiet | tail -n 1
    qtg evaluate --data qtg_runtime/data/sample --out results/sample --lengths 10,30,60 --quiet | tail -n 1
    [ -f "$RUN/hard.pt" ] || qtg calibrate "$RUN/best.pt" --data cache/both.npz --out "$RUN/hard.pt" --hard --quiet
    qtg export "$RUN/hard.pt" --npz "$RUN/hard.npz" --license "$LIC" --attribution "$ATTR"
    qtg export "$RUN/best.pt" --npz "$RUN/ungated.npz" --license "$LIC" --attribution "$ATTR"
    for gate in ungated hard; do
      qtg evaluate --data cache/both.npz --model "$RUN/$gate.npz" --out "results/test-gate-$gate" --lengths 10,30,60 \
        --methods qtg,interpolation --quiet | tail -n 1
    done
    qtg evaluate --data cache/both.npz --out "$RUN/test-only30" --lengths 30 --methods interpolation \
      --checkpoint "new=$RUN/best.pt" --no-plot --quiet | tail -n 1
    python benchmarks/novel_motion.py "$OLD" qtg_runtime/models/qtg.npz --data cache/both.npz --split test > "$RUN/novel-test.txt"
    python benchmarks/transformed_windows.py "$OLD" qtg_runtime/models/qtg.npz --data cache/both.npz --split test \
      > "$RUN/transformed-test.txt"
    python benchmarks/pair_models.py "$OLD" qtg_runtime/models/qtg.npz --turns 7 > "$RUN/pair.txt"
    python tools/release_figures.py results/test results/test-gate-ungated results/test-gate-hard
    python tools/release_figures.py "$RUN/test-only30" --method new
    echo "release.sh: probes in $RUN/novel-test.txt, $RUN/transformed-test.txt; speed in $RUN/pair.txt (time it again on a quiet machine if this one was busy)"
    ;;
  *) usage ;;
esac
