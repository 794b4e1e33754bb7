#!/usr/bin/env bash
# Regenerates the tables and figures of docs/RESULTS.md: every experiment over processes
# (lockstep, so the numbers are the same bit for bit on any machine and core count).
#   ./scripts/results.sh           # write docs/results/ (about 10 minutes on 2 cores)
#   ./scripts/results.sh --check   # regenerate into a temporary directory and compare the tables
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo build --release --quiet -p launch -p coordinator -p agent -p attacker
# docs/RESULTS.md is docs/RESULTS.in.md with each TABLE:<name> line replaced by docs/results/<name>.md.
render() {
  python3 - <<'PY'
import re
src = open("docs/RESULTS.in.md").read()
out = re.sub(r"^TABLE:(\w+)$", lambda m: open(f"docs/results/{m.group(1)}.md").read().rstrip(), src, flags=re.M)
open("docs/RESULTS.md", "w").write(out)
PY
}
check=false
[[ "${1:-}" == "--check" ]] && check=true
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for e in lmi delays fls baselines; do
  target/release/launch experiment "$e" --out "$work" > /dev/null
done
target/release/launch experiment attacks --seeds 3 --out "$work" > /dev/null
cp "$work/cases/combined-on-0/attacks.png" "$work/attacks.png"
if $check; then
  status=0
  for t in lmi delays fls baselines attacks; do
    if ! diff -u "docs/results/$t.md" "$work/$t.md"; then
      echo "docs/results/$t.md differs from a fresh run" >&2
      status=1
    fi
  done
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
mkdir -p docs/results
cp "$work"/*.md "$work"/*.csv "$work"/*.png docs/results/
render
echo "wrote docs/results/ and docs/RESULTS.md"
