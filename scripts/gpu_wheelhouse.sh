#!/usr/bin/env bash
# The packages scripts/gpu_check.sh needs on a GPU machine that has no network but has a
# CUDA build of torch (issue #36): made here, where pip can download, installed into a
# site folder for that machine's Python, packed and cut into parts small enough to travel.
#
#   bash scripts/gpu_wheelhouse.sh            # -> .gpu/1, .gpu/2, ... (.gpu/ is ignored)
#   PYVER=3.11 bash scripts/gpu_wheelhouse.sh # for another Python (3.12 by default)
#
# On the GPU machine, with every part copied into .gpu/ of the checkout, gpu_check.sh
# checks the parts against .gpu/1/MANIFEST, unpacks them into a folder of their own and puts
# it first on PYTHONPATH (scripts/gpu_site.sh). Left out, as that machine is expected to
# have them: torch and what it pulls in, numpy, absl-py, etils, cloudpickle, six, tqdm and
# matplotlib. A part is at most PART_MB (default: what keeps the checkout and one part
# under 64 MiB, the most one transfer to a lent machine carries here). Also: GPU_PARTS (the
# parts' folder, .gpu), SITE (an installed site folder to pack instead of downloading one),
# XZ_LEVEL (-9e).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-$([ -x .venv/bin/python ] && echo .venv/bin/python || echo python3)}"
PYVER="${PYVER:-3.12}"
OUT="${GPU_PARTS:-.gpu}"
# The versions this project's tests pass with: the warp and bench extras, and the core
# dependencies a bare CUDA image lacks that gpu_check.sh's commands import. mujoco-studio (the
# web viewer) is left out: `import mujoco` does not need it; so are the recording packages,
# which the check does not use (to record or replay there, set EXTRA="mcap==1.6.0 lz4==4.4.5
# zstandard==0.26.0 orjson==3.13.0 foxglove-sdk==0.30.3", about 20 MB more).
BINARY=(
    mujoco==4.2.0 mujoco-core==4.2.0 glfw==2.11.1 pyopengl==4.0.0
    mujoco-warp==4.2.0 warp-lang==1.20.1
    gymnasium==1.4.0 farama-notifications==0.0.6 protobuf==7.37.1
    pyglet==1.5.27 gym-notices==0.0.8
)
read -r -a extra <<<"${EXTRA:-}"
SOURCE=(vmas==1.5.2 gym==0.26.2)  # published as source archives only (pure Python)

if [ -e "$OUT" ] && [ -n "$(ls -A "$OUT")" ] && [ ! -f "$OUT/1/MANIFEST" ]; then
    echo "gpu_wheelhouse: $OUT holds files that are not this script's parts; name another" \
        "folder with GPU_PARTS" >&2
    exit 2
fi
# (a tracked file deleted from the working tree does not travel either: du skips it)
tree_mb=$(git ls-files -z --cached --others --exclude-standard \
    | { xargs -0 du -cb 2>/dev/null || true; } | tail -1 | awk '{print int($1 / 1048576) + 1}')
PART_MB="${PART_MB:-$((62 - tree_mb))}"
if [ "$PART_MB" -lt 1 ]; then
    echo "gpu_wheelhouse: the checkout is ${tree_mb} MiB, which leaves no room for a part" \
        "under 64 MiB; set PART_MB" >&2
    exit 2
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

download() {  # the packages into the site folder $1, for CPython $PYVER on x86-64 Linux
    local site=$1
    echo "gpu_wheelhouse: downloading for CPython $PYVER, manylinux x86-64, into a site folder"
    "$PYTHON" -m pip install --quiet --no-deps --no-compile --only-binary=:all: \
        --python-version "$PYVER" --implementation cp --abi "cp${PYVER/./}" --abi abi3 \
        --abi none --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
        --platform manylinux1_x86_64 --platform any \
        --target "$site" "${BINARY[@]}" "${extra[@]}"
    "$PYTHON" -m pip wheel --quiet --no-deps --wheel-dir "$work/wheels" "${SOURCE[@]}"
    "$PYTHON" -m pip install --quiet --no-deps --no-compile --target "$site" "$work"/wheels/*.whl
    # Tests, examples, their assets and MuJoCo's documentation are never imported; without
    # them the parts are one fewer (a part is a transfer)
    rm -rf "$site/warp/examples" "$site/warp/tests" "$site/mujoco_warp/test_data" \
        "$site/mujoco/doc" "$site/bin"
    find "$site/mujoco_warp" -name '*_test.py' -delete
}

site="${SITE:-$work/site}"
[ -n "${SITE:-}" ] || download "$site"

echo "gpu_wheelhouse: packing (xz; a few minutes on two cores)"
tar -C "$site" -cf - . | xz -T0 "${XZ_LEVEL:--9e}" >"$work/site.tar.xz"
rm -rf "$OUT"
mkdir -p "$OUT"
split -b "${PART_MB}M" -d -a 2 "$work/site.tar.xz" "$work/site.tar.xz.part"
parts=("$work"/site.tar.xz.part*)  # part00, part01, ...: the order to join them in
manifest="$work/MANIFEST"
echo "python $PYVER" >"$manifest"
echo "parts ${#parts[@]}" >>"$manifest"
for i in "${!parts[@]}"; do
    n=$((i + 1))
    mkdir -p "$OUT/$n"
    mv "${parts[$i]}" "$OUT/$n/"
    (cd "$OUT" && sha256sum "$n/$(basename "${parts[$i]}")") >>"$manifest"
done
mv "$manifest" "$OUT/1/MANIFEST"

echo "gpu_wheelhouse: ${#parts[@]} parts of at most $PART_MB MiB in $OUT/ (the checkout is" \
    "${tree_mb} MiB):"
du -sh "$OUT"/*
