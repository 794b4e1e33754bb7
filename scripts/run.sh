#!/usr/bin/env bash
# Runs a scenario (default: the bundled paper scenario, over processes); arguments go to `launch run`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cargo build --release --quiet -p launch -p coordinator -p agent -p attacker
exec target/release/launch run "$@"
