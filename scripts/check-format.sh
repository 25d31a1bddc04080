#!/usr/bin/env bash
# Fails when a C++ file of the project is not clang-formatted.
# --fix rewrites the files in place instead.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=(--dry-run -Werror)
[ "${1:-}" = "--fix" ] && mode=(-i)
mapfile -t files < <( (git ls-files '*.h' '*.cc'; git ls-files --others --exclude-standard '*.h' '*.cc') 2>/dev/null || find core server client tests bench -name '*.h' -o -name '*.cc')
[ ${#files[@]} -eq 0 ] && exit 0
clang-format "${mode[@]}" "${files[@]}"
echo "check-format: ${#files[@]} files ok"
