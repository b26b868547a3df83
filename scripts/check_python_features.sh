#!/usr/bin/env bash
# Checks that the Python extension, built alone as maturin builds it (`-p sonotwin-python`,
# no dev-dependencies), resolves every shared crate with the same features as the workspace's
# test build (`--workspace --all-targets`, dev-dependencies in). A crate resolved both ways is
# compiled twice, and for serde that is nearly the whole tree: CI would build twice.
# Prints the crates that differ and exits 1, or exits 0.
set -euo pipefail
cd "$(dirname "$0")/.."
features() {
    cargo tree "$@" -f '{p} {f}' --prefix none 2>/dev/null | grep -v ' (\*)$' | sort -u
}
python3 - <(features -p sonotwin-python -e normal,build) <(features --workspace -e normal,build,dev) <<'PY'
import sys

def load(path):
    out = {}
    for line in open(path):
        parts = line.split()
        if len(parts) < 2:
            continue
        feats = parts[-1] if len(parts) > 2 and not parts[-1].startswith("(") else ""
        out.setdefault(" ".join(parts[:2]), set()).update(f for f in feats.split(",") if f)
    return out

alone, tests = load(sys.argv[1]), load(sys.argv[2])
bad = [(k, sorted(tests[k] - alone[k]), sorted(alone[k] - tests[k]))
       for k in sorted(alone) if k in tests and alone[k] != tests[k]]
for name, test_only, alone_only in bad:
    print(f"{name}: test build only {test_only}, extension only {alone_only}")
if bad:
    print(f"{len(bad)} crates resolve differently: align them in python/Cargo.toml", file=sys.stderr)
    sys.exit(1)
print(f"the extension's {len(alone)} crates resolve as in the test build")
PY
