#!/usr/bin/env bash
# Runs a scenario (default: the bundled paper scenario, over processes); arguments go to `launch run`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# Every binary a README command starts: the run's processes, the recorder and the bridges.
cargo build --release --quiet -p launch -p coordinator -p agent -p attacker -p recorder -p bridge
exec target/release/launch run "$@"
