#!/usr/bin/env bash
# Re-vendor Foxglove's official JSON schemas from the @foxglove/schemas npm package.
# Writes services/common/uavris_common/foxglove_schemas/<Name>.json exactly as the
# package's dist/jsonschema module exports them (JSON.stringify, 2-space indent).
# Usage: scripts/vendor_foxglove_schemas.sh [VERSION]   (default 2.1.0; needs npm, node)
set -euo pipefail
version="${1:-2.1.0}"
names=(SceneUpdate)
out="$(cd "$(dirname "$0")/.." && pwd)/services/common/uavris_common/foxglove_schemas"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
npm pack --silent "@foxglove/schemas@${version}" >/dev/null
tar xzf "foxglove-schemas-${version}.tgz"
for name in "${names[@]}"; do
  node -e 'const s = require("./package/dist/jsonschema/index.js")[process.argv[1]];
           if (!s) { console.error("no schema " + process.argv[1]); process.exit(1); }
           process.stdout.write(JSON.stringify(s, null, 2) + "\n");' "$name" > "$out/$name.json"
  echo "wrote $out/$name.json"
done
sha512sum "foxglove-schemas-${version}.tgz"
