#!/usr/bin/env bash
# Run the paper's experiment grid (Fig. 1 / Table 2: 4 tasks x 4 dists x 5 seeds)
# or, with --ablation, the SAC-Beta-OMT ablation on Ant-v4 (Fig. 2), by calling
# mujoco_sac.py once per (task, variant) with its seeds grouped (--seeds 0 1 2 3 4).
# All logic lives in sweep.py; see `bash run_all.sh --help` and docs/sweep.md.
#
# Examples:
#   bash run_all.sh                                   # full grid, 80 runs, 16 processes
#   bash run_all.sh --group-size 1                    # one process per run
#   bash run_all.sh --ablation                        # ablation, 20 runs
#   bash run_all.sh --tasks Hopper-v4 --seeds 0 1 -- --total-steps 20000
#   bash run_all.sh --dry-run                         # print the commands
#   bash run_all.sh --ray --ray-address auto          # on a running Ray cluster
#
# Interpreter: $PYTHON if set, else the active virtualenv's ($VIRTUAL_ENV), else
# ./.venv's, else python3 (e.g. PYTHON=/work/venv/bin/python bash run_all.sh).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if [[ -z "${PYTHON:-}" ]]; then
  if [[ -n "${VIRTUAL_ENV:-}" && -x "$VIRTUAL_ENV/bin/python" ]]; then
    PYTHON="$VIRTUAL_ENV/bin/python"
  elif [[ -x "$here/.venv/bin/python" ]]; then
    PYTHON="$here/.venv/bin/python"
  elif command -v python3 >/dev/null 2>&1; then
    PYTHON=python3
  else
    PYTHON=python
  fi
fi
exec "$PYTHON" "$here/sweep.py" "$@"
