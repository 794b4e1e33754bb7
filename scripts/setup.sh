#!/usr/bin/env bash
# Installs the system packages the build needs, only when they are missing (idempotent).
#   scripts/setup.sh          # to build and run: reference BLAS/LAPACK (linked statically, see
#                             # docs/NUMERICS.md), the Fortran runtime, a font for the plots,
#                             # iproute2 (`ip`: network namespaces for `launch run --hosts`)
#   scripts/setup.sh --test   # also what the tests need: qemu-user (emulated CPUs), binutils (nm),
#                             # tmux (a pseudo-terminal for `launch top`)
set -euo pipefail

packages=(libblas-dev liblapack-dev libgfortran-12-dev fonts-dejavu-core iproute2)
if [[ "${1:-}" == "--test" ]]; then
  packages+=(qemu-user binutils tmux)
fi
missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
echo "setup: installing ${missing[*]}" >&2
sudo=""
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "setup: need root or sudo to install ${missing[*]}" >&2; exit 1; }
  sudo="sudo"
fi
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
