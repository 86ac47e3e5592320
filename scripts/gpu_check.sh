#!/usr/bin/env bash
# The prepared GPU check of issue 27: under 5 minutes on one GPU. One PASS/FAIL/SKIP/INFO
# line per check, a JSON of every value (default gpu_check.json; what each check measures:
# scripts/gpu_check.py's docstring). Without CUDA it runs the checks that need none and
# skips the rest, saying so. Exit status 1 when a check FAILs.
#
#   scripts/gpu_check.sh [--json FILE] [--compile] [--quick] [--only NAME,...] [--dry-run-on-cpu]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python}"
if [ -x "$here/../.venv/bin/python" ] && [ -z "${PYTHON:-}" ]; then
    python="$here/../.venv/bin/python"
fi
export PYTHONUNBUFFERED=1
exec "$python" "$here/gpu_check.py" "$@"
