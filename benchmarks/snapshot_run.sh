#!/usr/bin/env bash
# Commit-sized resumable snapshot of interrupted run directories: every file a resume reads, without the
# replay-buffer pickle (a Fetch run replays its action log, replay_actions.npz, instead) or the traces.
# Usage: bash benchmarks/snapshot_run.sh runs/VARIANT/ENV/CELL...  -> benchmarks/resume/VARIANT/ENV/CELL
# benchmarks/restore_runs.sh puts them back under runs/ in a later checkout.
set -euo pipefail
cd "$(dirname "$0")/.."
for run in "$@"; do
  rel=${run#runs/}
  [ "$rel" != "$run" ] || { echo "$run: give a run directory under runs/" >&2; exit 2; }
  [ -f "$run/checkpoint.zip" ] || [ -f "$run/checkpoint.pt" ] || [ -f "$run/agent/checkpoint.pt" ] || {
    echo "$run has no checkpoint" >&2; exit 2; }
  if [ -f "$run/replay_buffer.pkl" ] && [ ! -f "$run/replay_actions.npz" ]; then  # saved before action logs
    ${PY:-.venv/bin/python} -c "import sys; from precondrl.agents.sac_her import export_action_log as e; e(sys.argv[1])" "$run"
  fi
  dest=benchmarks/resume/$rel
  rm -rf "$dest" && mkdir -p "$dest"
  find "$run" -maxdepth 1 -type f ! -name replay_buffer.pkl ! -name 'trace_*' ! -name '*.tmp*' -exec cp {} "$dest/" \;
  if [ -d "$run/agent" ]; then  # the taxi trainer's own files; its checkpoint (replay included) gzipped
    mkdir -p "$dest/agent"
    find "$run/agent" -maxdepth 1 -type f ! -name 'checkpoint.pt' ! -name '*.tmp*' -exec cp {} "$dest/agent/" \;
    [ ! -f "$run/agent/checkpoint.pt" ] || gzip -c "$run/agent/checkpoint.pt" > "$dest/agent/checkpoint.pt.gz"
  fi
  echo "$dest: $(du -sh "$dest" | cut -f1)"
done
