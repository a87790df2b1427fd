#!/usr/bin/env bash
# Run every benchmark in turn on a quiet machine (load average well below the core count: each
# result file records it, with the CPU model); each writes its figures to bench/results/.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg)"
for b in flow membrane transport ib crossslot coupled; do
    echo "=== bench/$b.py $*"
    /usr/bin/time -f "bench/$b.py: %e s" $PY bench/$b.py "$@" || echo "bench/$b.py FAILED"
done
