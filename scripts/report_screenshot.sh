#!/usr/bin/env bash
# A screenshot of a report page in headless Chromium, as the README shows it:
#   scripts/report_screenshot.sh [REPORT_DIR] [OUT.png] [HEIGHT_PX]
# (defaults: results/report, docs/images/report.png, 2400 px of the page's top).
set -euo pipefail
cd "$(dirname "$0")/.."
dir="${1:-results/report}"
out="${2:-docs/images/report.png}"
height="${3:-2400}"
if [[ ! -f "$dir/index.html" ]]; then
  echo "report_screenshot: no $dir/index.html (run ./scripts/main.sh, or sonotwin report ... --out $dir)" >&2
  exit 1
fi
browser="$(command -v chromium || command -v chromium-browser || true)"
if [[ -z "$browser" ]]; then
  echo "report_screenshot: no Chromium (scripts/install_chromium.sh)" >&2
  exit 1
fi
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
"$browser" --headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run \
  --user-data-dir="$profile" --window-size=1100,"$height" \
  --screenshot="$(realpath -m "$out")" "file://$(realpath "$dir")/index.html" 2>/dev/null
echo "screenshot: $out"
