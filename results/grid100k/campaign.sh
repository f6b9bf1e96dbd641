#!/usr/bin/env bash
# The 10^5-step grid of results/grid100k/README.md, run from a pinned commit.
#
#   setsid nohup bash results/grid100k/campaign.sh >/dev/null 2>&1 &   # start, or start again
#
# Idempotent: the sweep skips finished runs and resumes unfinished ones from their
# checkpoints, so the script may be stopped at any moment and started again.
# * The code runs from a git worktree of the commit in results/grid100k/PINNED, at
#   .campaign/code (ignored), so work on main never changes a run in flight. A run never
#   changes commit: the script refuses (exit 2) to resume a run that another commit began.
#   Move PINNED to a newer commit only between groups, once the engine's equivalence tests
#   pass on it (python -m pytest tests/test_engine.py tests/test_update.py tests/test_resume.py).
# * Order: SAC-Normal to 1.5e4 steps first, then Beta-OMT, Beta-AD and TanhNormal to 1e5,
#   task by task (Walker2d, HalfCheetah, Ant, Hopper); 2 processes of 1 thread each.
# * Each group whose 5 runs have ended gets its text files (config.json, progress.csv,
#   result.json) committed to the checkout's current branch at once, and nothing else.
# * Its own log: results/grid100k/campaign.log (ignored); the sweep's per-process logs:
#   results/grid100k/runs/logs/ (ignored).
# * Checkpoints and buffers are ignored files. Where they do not outlive a session (a fresh
#   checkout keeps only text files), a run cut off by the session's end cannot resume: delete
#   its directory, and start only the groups that end within the session, e.g.
#   CAMPAIGN_TASKS="Ant-v4" CAMPAIGN_DISTS="beta_omt beta_ad" bash results/grid100k/campaign.sh
#   (phase 2 then runs those tasks x variants only; each defaults to the whole list).
# * CAMPAIGN_JOBS=1 runs one group at a time on both cores (the sweep gives each process
#   cpu_count // jobs threads): it ends sooner, by less than a short benchmark's 1.49x
#   (results/grid100k/README.md, "Which VM can run a group").
# Pause it for a speed measurement: kill -STOP -"$(cat results/grid100k/campaign.pgid)",
# then kill -CONT -"$(cat results/grid100k/campaign.pgid)".
set -euo pipefail

# The whole script is one function, read before it runs: editing this file while a campaign
# runs cannot change what that campaign does next.
main() {
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"
runs="$here/runs"
code="$repo/.campaign/code"
log="$here/campaign.log"
commit="$(git -C "$repo" rev-parse "$(cat "$here/PINNED")")"
PYTHON="${PYTHON:-$repo/.venv/bin/python}"
JOBS="${CAMPAIGN_JOBS:-2}"
read -ra BETA_TASKS <<<"${CAMPAIGN_TASKS:-Walker2d-v4 HalfCheetah-v4 Ant-v4 Hopper-v4}"
read -ra BETA_DISTS <<<"${CAMPAIGN_DISTS:-beta_omt beta_ad tanh_normal}"

exec >>"$log" 2>&1
say() { echo "[$(date -u +%FT%TZ)] $*"; }
ps -o pgid= $$ | tr -d ' ' >"$here/campaign.pgid"

# The pinned worktree (made once; moved to PINNED when that changes between groups).
if [[ ! -e "$code/.git" ]]; then
  git -C "$repo" worktree prune
  git -C "$repo" worktree add --detach "$code" "$commit"
elif [[ "$(git -C "$code" rev-parse HEAD)" != "$commit" ]]; then
  git -C "$code" checkout --detach -q "$commit"
fi

# A run that another commit began is never resumed by this one.
for cfg in "$runs"/*/*/seed_*/config.json; do
  [[ -e "$cfg" ]] || continue
  [[ -e "$(dirname "$cfg")/result.json" ]] && continue
  began="$("$PYTHON" -c 'import json,sys; print(json.load(open(sys.argv[1])).get("git_commit"))' "$cfg")"
  if [[ "$began" != "$commit" ]]; then
    say "refused: $cfg began on $began, PINNED is $commit; finish it on $began or delete its run directory"
    exit 2
  fi
done

# Commit each (task, variant) group whose runs have all ended, text files only.
commit_finished() {
  local cell files
  for cell in "$runs"/*/*/; do
    [[ -d "$cell" && "$(basename "$(dirname "$cell")")" != logs ]] || continue
    compgen -G "$cell/seed_*/config.json" >/dev/null || continue
    local open=0
    for run in "$cell"seed_*/; do [[ -e "$run/result.json" ]] || open=1; done
    [[ $open == 0 ]] || continue
    files=$(cd "$repo" && ls "${cell#"$repo"/}"seed_*/{config.json,progress.csv,result.json} 2>/dev/null)
    [[ -n "$(cd "$repo" && git status --porcelain -- $files)" ]] || continue
    local name="${cell#"$runs"/}"
    if (cd "$repo" && git add -- $files && git commit -q --only -m "results/grid100k: ${name%/} (commit ${commit:0:7})" -- $files); then
      say "committed ${name%/}"
    else
      say "commit of ${name%/} failed; retried at the next poll"
    fi
  done
}

watch_groups() { while sleep 60; do commit_finished; done; }
watch_groups &
watcher=$!
trap 'kill $watcher 2>/dev/null || true' EXIT

say "campaign at $commit ($("$PYTHON" -c 'import torch; print(torch.backends.cpu.get_cpu_capability())'))"
cd "$code"
export PYTHON
say "phase 1: SAC-Normal to 15000 steps"
bash run_all.sh --dists normal --logdir "$runs" --jobs "$JOBS" -- --total-steps 15000 || say "phase 1 exit $?"
commit_finished
say "phase 2: bounded policies to 100000 steps"
bash run_all.sh --tasks "${BETA_TASKS[@]}" --dists "${BETA_DISTS[@]}" --logdir "$runs" --jobs "$JOBS" \
  -- --total-steps 100000 || say "phase 2 exit $?"
commit_finished
say "campaign ended"
}
main "$@"; exit $?  # one line: bash reads it whole before main runs
