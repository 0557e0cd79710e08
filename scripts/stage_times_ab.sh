#!/bin/bash
# Two builds of the `stage_times` example side by side, on this noisy machine's terms: their runs alternate, and
# what counts is the median of the per-pair ratios, not either build's own figure.
#   scripts/stage_times_ab.sh OLD NEW STAGE [PAIRS=9] [RUNS=15]
# OLD, NEW: `stage_times` binaries (copy target/release/examples/stage_times aside before rebuilding);
# STAGE: a case of `stage_times` (rasterize, bin, project, forward, ...), timed on the frustum scene (or the
# scene SCENE names: SCENE=room), RUNS runs each. Prints both builds' medians and minima and the median ratio
# NEW / OLD.
set -euo pipefail
if [ $# -lt 3 ]; then
  echo "usage: $0 OLD NEW STAGE [PAIRS] [RUNS]" >&2
  exit 2
fi
old=$1 new=$2 stage=$3 pairs=${4:-9} runs=${5:-15} scene=${SCENE:-frustum}
for binary in "$old" "$new"; do
  [ -x "$binary" ] || { echo "$0: $binary is not an executable stage_times build" >&2; exit 2; }
done
for _ in $(seq "$pairs"); do
  a=$("$old" "$scene" "$runs" "$stage" | tail -1 | awk '{print $2}')
  b=$("$new" "$scene" "$runs" "$stage" | tail -1 | awk '{print $2}')
  echo "$a $b"
done | python3 -c "
import statistics as st, sys
pairs = [tuple(map(float, line.split())) for line in sys.stdin]
old, new = [a for a, _ in pairs], [b for _, b in pairs]
ratio = st.median(b / a for a, b in pairs)
print(f'old median {st.median(old):.2f} min {min(old):.2f}  new median {st.median(new):.2f} min {min(new):.2f}  '
      f'ratio new/old {ratio:.3f}')
"
