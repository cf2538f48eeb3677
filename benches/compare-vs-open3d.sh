#!/usr/bin/env bash
# twinspect compare vs Open3D, side by side, on the same pairs and cores.
#
#   benches/compare-vs-open3d.sh [SIZES]      SIZES: comma list, default 100000,1000000
#
# 1. builds the release binary;
# 2. writes the synthetic anchor pairs (10 m lattice tower, σ = 2 cm, scale
#    1.05, cut arm, swung hammer, 12 cm dent, added box) and the Brighton
#    Beach pair to $TARGET/bench-data (cargo bench --bench compare -- --generate-only);
# 3. creates $TARGET/bench-venv with Open3D (PyPI open3d-cpu) and numpy;
# 4. runs both pipelines per case with 2 threads each (OMP_NUM_THREADS and
#    RAYON_NUM_THREADS) and prints one row per pipeline: time per stage and
#    end to end, peak memory, rotation/translation/scale error, point-level
#    precision and recall; then the bunny scans (registration only).
#
# SHARED (default: ../shared/data beside the repository) holds the real data.
set -euo pipefail

root="$(cd "$(dirname "$0")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$root/target}"
sizes="${1:-100000,1000000}"
shared="${SHARED:-$root/../shared/data}"
data="$target/bench-data"
venv="$target/bench-venv"
threads="${THREADS:-2}"

cd "$root"
cargo build --release --bin twinspect
cargo bench --bench compare -- --sizes "$sizes" --generate-only --shared "$shared"

if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet numpy open3d-cpu
fi
if ! "$venv/bin/python" -c "import open3d" 2>/dev/null; then
    # Open3D's wheel links libusb; Debian's package provides it.
    if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
        apt-get install -y -q libusb-1.0-0 >/dev/null || { apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null; }
    fi
    "$venv/bin/python" -c "import open3d" || { echo "Open3D does not import in $venv (see above)" >&2; exit 1; }
fi

export OMP_NUM_THREADS="$threads" RAYON_NUM_THREADS="$threads" BENCH_DATA="$data"
cases=()
IFS=',' read -r -a list <<< "$sizes"
for n in "${list[@]}"; do cases+=("lattice-$n"); done
[ -d "$data/brighton" ] && cases+=("brighton")
echo "load before the run: $(uptime)"
"$venv/bin/python" "$root/benches/compare_open3d.py" table "$target/release/twinspect" "$data" "${cases[@]}"
"$venv/bin/python" "$root/benches/compare_open3d.py" bunny "$target/release/twinspect" "$shared"
echo "load after the run: $(uptime)"
