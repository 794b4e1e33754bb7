#!/usr/bin/env bash
# Runs a scenario (default: the bundled paper scenario); arguments go to `launch run`.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
cargo build --release --quiet -p launch
exec target/release/launch run "$@"
