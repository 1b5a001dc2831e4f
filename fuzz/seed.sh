#!/usr/bin/env bash
# Seeds the fuzz corpora from ../shared/data: every file of bvh-corpus and
# a few Bandai clips, each cut to its hierarchy and first 20 frames (with
# `Frames:` rewritten to match), so seeds stay under the -max_len the runs
# use and the corpus is kilobytes, not megabytes. Nothing here is committed.
set -euo pipefail
cd "$(dirname "$0")"
data=../../shared/data
if [ ! -d "$data/bvh-corpus" ] || [ ! -d "$data/bandai-sample" ]; then
  echo "error: $data (bvh-corpus, bandai-sample) is missing" >&2
  exit 1
fi
frames=20
for target in parse_bvh roundtrip_bvh; do
  out=corpus/$target
  mkdir -p "$out"
  for f in "$data"/bvh-corpus/*.bvh $(ls "$data"/bandai-sample/*.bvh | awk 'NR % 70 == 1'); do
    # Lines up to `Frame Time:`, then `frames` motion lines; the count line
    # says how many were kept (CR line ends are kept as they were).
    awk -v keep=$frames '
      /^[ \t]*Frames:/ { total = $2 + 0; n = (total < keep) ? total : keep;
                         cr = (substr($0, length($0)) == "\r") ? "\r" : "";
                         print "Frames: " n cr; next }
      motion == 1 { if (++m > n) exit; print; next }
      /^[ \t]*Frame Time:/ { print; motion = 1; next }
      { print }' "$f" > "$out/$(basename "$f")"
  done
done
ls corpus/* | head -3
du -sh corpus
