# shellcheck shell=bash
# Sourced by scripts/gpu_check.sh: the packages scripts/gpu_wheelhouse.sh packed, where
# their parts were copied into GPU_PARTS (.gpu), checked against the parts' MANIFEST (the
# count, each part's sha256, the Python), unpacked into a folder of their own (GPU_SITE) and
# put first on PYTHONPATH. Nothing to do without a MANIFEST; one line and status 2 for a
# part missing or damaged, or another Python. Needs PYTHON set.
gpu_site() {
    local parts="${GPU_PARTS:-.gpu}"
    local site="${GPU_SITE:-${TMPDIR:-/tmp}/swarm-mj-gpu-site}"
    local manifest="$parts/1/MANIFEST"
    [ -f "$manifest" ] || return 0
    local want packed have
    want=$(awk '$1 == "parts" {print $2}' "$manifest")
    packed=$(head -1 "$manifest")
    if ! (cd "$parts" && tail -n +3 1/MANIFEST | sha256sum --check --quiet --strict) 2>/dev/null
    then
        echo "gpu_check: $parts holds $(find "$parts" -name 'site.tar.xz.part*' | wc -l) of" \
            "the $want parts its MANIFEST lists, or a damaged one: copy them all again" \
            "(scripts/gpu_wheelhouse.sh made them)"
        return 2
    fi
    have=$("$PYTHON" -c 'import sys; print("python %d.%d" % sys.version_info[:2])')
    if [ "$have" != "$packed" ]; then
        echo "gpu_check: $parts was packed for $packed, this is $have: pack it again with" \
            "PYVER=${have#python } bash scripts/gpu_wheelhouse.sh"
        return 2
    fi
    rm -rf "$site" && mkdir -p "$site"
    # Python's lzma and tarfile, not the xz program, which a bare image may lack
    (cd "$parts" && tail -n +3 1/MANIFEST | awk '{print $2}' | xargs cat) | "$PYTHON" -c '
import lzma, sys, tarfile
with tarfile.open(fileobj=lzma.open(sys.stdin.buffer), mode="r|") as tar:
    tar.extractall(sys.argv[1], **({"filter": "data"} if hasattr(tarfile, "data_filter") else {}))
' "$site" || return 2
    export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
    echo "gpu_check: the packages of $parts ($want parts, $packed) in $site"
}
