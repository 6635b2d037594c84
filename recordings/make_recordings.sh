#!/usr/bin/env bash
# Regenerate every bundled recording with the exact commands listed in recordings/README.md, then
# print the README table's measured columns (frames, length, beams, ground truth, image).
#
#   recordings/make_recordings.sh            # all files
#   recordings/make_recordings.sh --table    # only print the table rows of the files present
#
# DATASETS (default /work/shared/datasets) holds radish_corrected_carmen/ and osm_roadmap_fixtures/.
# The real-log imports are deterministic: running this twice gives byte-identical files
# (tests/test_recordings_bundled.py checks it for the real logs).
set -euo pipefail
cd "$(dirname "$0")/.."
DATASETS="${DATASETS:-/work/shared/datasets}"
RADISH="$DATASETS/radish_corrected_carmen"
OSM="$DATASETS/osm_roadmap_fixtures"
PY="${PYTHON:-python}"
hiermap() { "$PY" -m services.cli "$@"; }

if [[ "${1:-}" != "--table" ]]; then
  # --- real logs (Radish, SLAM-corrected; raw odometry rebuilt from the ODOM chain) ---
  hiermap import carmen "$RADISH/intel-corrected.log.gz" -o recordings/intel.mcap
  hiermap import carmen "$RADISH/aces-corrected.log.gz" -o recordings/aces.mcap
  hiermap import carmen "$RADISH/csail-corrected.log.gz" -o recordings/csail.mcap
  hiermap import carmen "$RADISH/infinite-corridor-corrected.log.gz" -o recordings/infinite-corridor.mcap
  # --- simulated (hiermap sim) ---
  if "$PY" -m services.cli sim --help >/dev/null 2>&1; then
    # --no-foxglove keeps the files small (the Foxglove channels double the size); seed 2 gives
    # 3 same-direction + 1 opposite-direction revisits within 1 km.
    hiermap sim -o recordings/jungle.mcap --length-m 1000 --seed 2 --foxglove-scan-every 10
    hiermap sim --osm "$OSM/monaco.osm.gz" -o recordings/monaco.mcap --foxglove-scan-every 10
    # two vehicles on different, overlapping routes (UGV 2 enters UGV 1's roads after half of its
    # route): the compose fleet's scenario (cross-vehicle relocalization, merged map); 5 Hz scans
    hiermap sim -o recordings/fleet.mcap --vehicles 2 --length-m 250 --seed 1 --config recordings/fleet-sim.json --foxglove-scan-every 10
  else
    echo "hiermap sim is not available: skipped jungle.mcap and monaco.mcap" >&2
  fi
fi

"$PY" - <<'EOF'
"""Print one README table row (measured columns) per bundled recording."""
from pathlib import Path

from schemas.recording import recording_info, recording_length_m

for path in sorted(Path("recordings").glob("*.mcap")):
    info = recording_info(path)
    length = recording_length_m(path)  # summed over the vehicles of a fleet recording
    print(f"| `{path.name}` | {info['frames']} | {length:.1f} | {info['beams']} | "
          f"{'yes' if info['has_ground_truth'] else 'no'} | {'yes' if info['has_image'] else 'no'} |"
          f"  ({path.stat().st_size / 1e6:.2f} MB)")
EOF
