#!/usr/bin/env bash
# The bundled example: every preset checked against the Cornell-box event strings in
# fixtures/cbox-paths.txt, then one expression translated. Run from the repository root:
#   bash tools/demo.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet
bin=target/release/pathlog
paths=fixtures/cbox-paths.txt
echo "Presets ($bin presets):"
"$bin" presets
for name in $("$bin" presets --json | python3 -c 'import json,sys; print(" ".join(p["name"] for p in json.load(sys.stdin)))'); do
    # Parameterised presets get labels of the bundled scene.
    arg=$name
    case "$name" in
        *:X,Y) arg=${name%%:*}:tall_box,short_box ;;
        *material*:X) arg=${name%%:*}:glass ;;
        *:X) arg=${name%%:*}:floor ;;
    esac
    n=$("$bin" check --preset "$arg" --paths-file "$paths" --json 2>/dev/null \
        | python3 -c 'import json,sys; r=json.load(sys.stdin); print(sum(x["matched"] for x in r), "of", len(r))')
    printf '%-44s matches %s paths\n' "$arg" "$n"
done
echo
echo "How GI is read:"
"$bin" translate --preset gi
echo
echo "Why a path is not direct diffuse lighting:"
"$bin" check --explain 'C<RD>L' "C<RD'floor''mwhite'><RD'tall_box''mwhite'><L'ceiling_light'>"
echo
echo "A log written as a third-party renderer would (examples/write_log.rs):"
log=$(mktemp -d)/example.plog
cargo run --release --quiet --example write_log -- "$log"
"$bin" info "$log"
"$bin" verify "$log"
