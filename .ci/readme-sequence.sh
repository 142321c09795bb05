#!/usr/bin/env bash
# The README's Quick start as a new user runs it, one command after the other in one fresh
# clone: command 1 (install, plan the sample), command 2 (editable install, ruff, the whole
# test suite), then command 1 again. Each command is taken from README.md's ```sh block that
# starts with "# 1." / "# 2.", so this script runs what the README says, not a copy of it.
#
#   .ci/readme-sequence.sh [N ...]   commands in this order (default: 1 2 1)
#
# It clones the repository's committed HEAD (uncommitted changes are not part of the run).
# Command 2 runs the full test suite, so with .ci/run's own command 2 CI runs it twice.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
order=("$@")
[ ${#order[@]} -gt 0 ] || order=(1 2 1)

readme_command() {  # the command lines of the clone's README ```sh block headed "# N. ..."
    awk -v n="$1" '
        /^```sh$/ { inblock = 1; first = 1; keep = 0; next }
        /^```$/   { inblock = 0; next }
        inblock && first { first = 0; keep = ($0 ~ ("^# " n "\\. ")); next }
        inblock && keep && !/^#/ { print }' README.md
}

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# a new user's empty per-user caches (flankcam's numba kernels compile from scratch), but
# pip keeps the runner's download cache
export PIP_CACHE_DIR="${PIP_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/pip}"
export XDG_CACHE_HOME="$work/cache"
git clone -q "$repo" "$work/clone"
cd "$work/clone"
for n in "${order[@]}"; do
    cmd="$(readme_command "$n")"
    if [ -z "$cmd" ]; then
        echo "readme-sequence: README.md has no \`\`\`sh block starting with '# $n.'" >&2
        exit 1
    fi
    echo "readme-sequence: command $n: $cmd" >&2
    start=$SECONDS
    if ! bash -euo pipefail -c "$cmd"; then
        echo "readme-sequence: command $n failed (order: ${order[*]})" >&2
        exit 1
    fi
    echo "readme-sequence: command $n passed in $((SECONDS - start)) s" >&2
done
