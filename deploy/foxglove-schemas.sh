#!/bin/sh
# Foxglove's own JSON Schemas of the types `amps export --foxglove` writes, from the pinned npm
# package @foxglove/schemas (its dist/jsonschema), into amps/foxglove/ with the package's integrity.
set -eu
VERSION=2.1.0
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && npm pack --silent "@foxglove/schemas@$VERSION" > /dev/null && tar xzf "foxglove-schemas-$VERSION.tgz")
node -e "
const j = require('$tmp/package/dist/jsonschema/index.js'), fs = require('fs');
for (const k of ['Grid', 'SceneUpdate', 'FrameTransform', 'Log']) fs.writeFileSync('amps/foxglove/' + k + '.json', JSON.stringify(j[k], null, 1));
"
printf '@foxglove/schemas %s %s\n' "$VERSION" "$(npm view "@foxglove/schemas@$VERSION" dist.integrity)" > amps/foxglove/SOURCE
