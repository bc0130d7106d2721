#!/usr/bin/env bash
# Runs every cargo-fuzz target of vpslam one after the other, SECONDS each (default 600),
# with seed inputs taken from tests/corpus/. Needs cargo-fuzz (`cargo install cargo-fuzz`)
# and, on stable Rust, RUSTC_BOOTSTRAP=1 (set here) for the sanitizer flags.
#
#   fuzz/run.sh [SECONDS] [TARGET...]
#
# New inputs go to fuzz/corpus/TARGET, crashes to fuzz/artifacts/TARGET (both gitignored);
# each target's log is fuzz/logs/TARGET.log (also gitignored) and ends with libFuzzer's
# `Done N runs in T second(s)`.
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(detections ascii mat map_csv problem_json config_toml)
export RUSTC_BOOTSTRAP=1
c=tests/corpus
seed() { # seed TARGET FILE...
    local dir=fuzz/corpus/$1
    shift
    mkdir -p "$dir"
    for f in "$@"; do
        [ -f "$f" ] && cp "$f" "$dir/seed-$(echo "$f" | tr '/' '_')"
    done
    return 0
}
seed detections $c/base/detections/* $c/detections/*/*
seed ascii $c/base/ascii/* $c/ascii/*/* $c/detect/*.txt
# One input holding the four ASCII files, split by the target at 0xFF bytes.
{ cat $c/base/ascii/Sensors_manager.txt; printf '\377'; cat $c/base/ascii/DRS.txt; printf '\377'
  cat $c/base/ascii/GPS.txt; printf '\377'; cat $c/base/ascii/LASER.txt; } > fuzz/corpus/ascii/seed-ascii-set
seed problem_json $c/base/problem.json $c/problem/*
seed config_toml $c/config/*
mkdir -p fuzz/corpus/map_csv fuzz/corpus/mat fuzz/logs
printf 'x,y\n1.5,-2\n3,4e2\n' > fuzz/corpus/map_csv/seed-xy
printf 'id, x , y,z\n1,0,0,9\n2,"5",6,\n' > fuzz/corpus/map_csv/seed-quoted
# The mat target puts a valid header before inputs whose first byte is odd: an empty
# body and an empty 1x1 double named `x` (both after that byte).
printf '\001' > fuzz/corpus/mat/seed-header-only
printf '\001\016\000\000\000\070\000\000\000\006\000\000\000\010\000\000\000\006\000\000\000\000\000\000\000\005\000\000\000\010\000\000\000\001\000\000\000\001\000\000\000\001\000\001\000x\000\000\000\011\000\000\000\010\000\000\000\000\000\000\000\000\000\360\077' > fuzz/corpus/mat/seed-x
for t in "${targets[@]}"; do
    max_len=4096
    [ "$t" = ascii ] && max_len=16384
    echo "== $t: ${seconds}s" >&2
    cargo fuzz run "$t" "fuzz/corpus/$t" -- -max_total_time="$seconds" -max_len=$max_len \
        -print_final_stats=1 2>&1 | tee "fuzz/logs/$t.log" | grep -E "^(Done|==|stat::number_of_executed_units|SUMMARY|INFO: Running)" >&2 || true
done
