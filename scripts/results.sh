#!/usr/bin/env bash
# Regenerates the tables and figures of docs/RESULTS.md: every experiment as an ensemble of
# ENSEMBLE runs per case (default 20; means with 95% confidence intervals), the delays over
# processes, the others in-process (lockstep runs are bit-identical to in-process ones, and every
# trajectory is the same bytes on any x86-64 CPU: docs/NUMERICS.md).
#   ./scripts/results.sh           # write docs/results/ (about an hour on 2 cores)
#   ./scripts/results.sh --check   # regenerate into a temporary directory and compare the tables
#   ./scripts/results.sh [--check] --resolve MODE
#       # every experiment with mpc.resolve = MODE (every_step | triggered | offline) into
#       # docs/results-MODE/ (docs/RESULTS.md stays the default's); cases run --jobs = all cores
#   ./scripts/results.sh --work DIR   # keep the runs in DIR (not a temporary directory) and skip
#       # the experiments and members DIR already holds: a stopped regeneration resumes where it
#       # stopped
set -euo pipefail
cd "$(dirname "$0")/.."
check=false
resolve=
keep=
while [[ $# -gt 0 ]]; do
  case "$1" in
    --check) check=true; shift ;;
    --resolve) resolve="${2:?--resolve needs a mode}"; shift 2 ;;
    --work) keep="${2:?--work needs a directory}"; shift 2 ;;
    *) echo "usage: $0 [--check] [--resolve every_step|triggered|offline] [--work DIR]" >&2; exit 2 ;;
  esac
done
results=docs/results
extra=()
if [[ -n $resolve ]]; then
  results=docs/results-$resolve
  extra=(--resolve "$resolve")
fi
./scripts/setup.sh
cargo build --release --quiet -p launch -p coordinator -p agent -p attacker -p bridge  # bridge: the network experiment
n=${ENSEMBLE:-20}
# docs/RESULTS.md is docs/RESULTS.in.md with each TABLE:<name> line replaced by docs/results/<name>.md.
render() {
  python3 - <<'PY'
import re
src = open("docs/RESULTS.in.md").read()
out = re.sub(r"^TABLE:(\w+)$", lambda m: open(f"docs/results/{m.group(1)}.md").read().rstrip(), src, flags=re.M)
open("docs/RESULTS.md", "w").write(out)
PY
}
resume=()
if [[ -n $keep ]]; then
  mkdir -p "$keep"
  work=$(cd "$keep" && pwd)
  # Members a stopped run finished are kept (same command, scenario and script).
  resume=(--resume)
else
  work=$(mktemp -d)
  trap 'rm -rf "$work"' EXIT
fi
# Resilience runs once per swarm size (its own tables: resilience_16, resilience_64), so that
# each fits in a sitting: 16 robots take about 25 minutes on 2 cores, 64 robots about 140
# (1440 member runs at 10.5 a minute on 2 idle cores).
experiments=(lmi delays fls baselines attacks resolve certificate resilience_16 resilience_64)
for e in "${experiments[@]}"; do
  # An experiment writes its table last: one that is there is complete.
  if [[ -n $keep && -e $work/$e.md ]]; then
    echo "results: $e already in $work" >&2
    continue
  fi
  mode=--in-process
  [[ $e == delays ]] && mode=
  echo "results: $e ($n runs per case) $(date +%T)" >&2
  if [[ $e == resilience_* ]]; then
    out="$work/$e"
    target/release/launch experiment resilience --robots "${e#resilience_}" --ensemble "$n" $mode \
      "${extra[@]}" "${resume[@]}" --out "$out" > /dev/null
    for f in "$out"/resilience.*; do
      cp "$f" "$work/$e${f##*/resilience}"
    done
  else
    target/release/launch experiment "$e" --ensemble "$n" $mode "${extra[@]}" "${resume[@]}" --out "$work" > /dev/null
  fi
done
cp "$work/cases/combined-on/0/attacks.png" "$work/attacks.png"
if $check; then
  status=0
  for t in "${experiments[@]}"; do
    # The tables, the verdicts as data and the per-member values they come from.
    for f in "$t.md" "$t.verdicts.csv" "$t.members.csv"; do
      [[ -e $work/$f || -e $results/$f ]] || continue
      if ! diff -u "$results/$f" "$work/$f" > "$work/diff.txt"; then
        head -40 "$work/diff.txt"
        echo "$results/$f differs from a fresh run" >&2
        status=1
      fi
    done
  done
  if [[ -n $resolve ]]; then
    [[ $status == 0 ]] && echo "every table of $results matches a fresh run"
    exit $status
  fi
  cp docs/RESULTS.md "$work/RESULTS.committed.md"
  render
  if ! diff -q docs/RESULTS.md "$work/RESULTS.committed.md" > /dev/null; then
    echo "docs/RESULTS.md is not docs/RESULTS.in.md with the current tables: run ./scripts/results.sh" >&2
    cp "$work/RESULTS.committed.md" docs/RESULTS.md
    status=1
  fi
  [[ $status == 0 ]] && echo "every table of docs/results and docs/RESULTS.md matches a fresh run"
  exit $status
fi
mkdir -p "$results"
cp "$work"/*.md "$work"/*.csv "$work"/*.png "$results/"
if [[ -n $resolve ]]; then
  echo "wrote $results/"
  exit 0
fi
render
echo "wrote docs/results/ and docs/RESULTS.md"
