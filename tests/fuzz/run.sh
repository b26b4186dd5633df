#!/usr/bin/env bash
# Fuzz one target for a bounded time and print what happened:
#
#     tests/fuzz/run.sh TARGET SECONDS      # TARGET: dataset_reader regions_scan page_directives claims_registry chapter_toml, or all
#
# Builds the fuzz crate (nightly + cargo-fuzz, installed from crates.io if missing), seeds the
# corpus from the course's own files, runs libFuzzer for SECONDS, and prints one line per target:
# "fuzz TARGET: N executions in S s, K findings". Exits 1 if anything was found (the crash
# inputs are in tests/fuzz/artifacts/TARGET/; replay one with `run.sh TARGET 0 FILE`).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
targets=(dataset_reader regions_scan page_directives claims_registry chapter_toml)

if [ $# -lt 2 ]; then
  echo "usage: $0 TARGET|all SECONDS [CRASH_FILE]   (targets: ${targets[*]})" >&2
  exit 2
fi
target="$1" secs="$2" replay="${3:-}"
case "$secs" in ''|*[!0-9]*) echo "$0: SECONDS must be a whole number, got '$secs'" >&2; exit 2 ;; esac

# The native libraries course-check links (same defaults as the Makefile).
export MUJOCO_DYNAMIC_LINK_DIR="${MUJOCO_DYNAMIC_LINK_DIR:-$root/.native/mujoco/lib}"
export LIBTORCH="${LIBTORCH:-$root/.native/torch-venv/lib/python3.11/site-packages/torch}"
# The main crate's rpath is not applied to another package's binaries.
export LD_LIBRARY_PATH="$LIBTORCH/lib:$MUJOCO_DYNAMIC_LINK_DIR${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "$0: needs the nightly toolchain (rustup toolchain install nightly)" >&2
  exit 2
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "$0: installing cargo-fuzz from crates.io" >&2
  cargo install cargo-fuzz --locked
fi

# 16 codegen units, not cargo-fuzz's release default of 1, and opt-level 1 (FUZZ_OPT_LEVEL):
# every crate under the targets (parquet, arrow, tch, mujoco-rs) is compiled instrumented, and
# that build is most of a `make fuzz` of 15 s per target. The runs are slower; for long
# fuzzing, `FUZZ_OPT_LEVEL=3 make fuzz FUZZ_SECONDS=600`.
export CARGO_PROFILE_RELEASE_OPT_LEVEL="${FUZZ_OPT_LEVEL:-1}"

if [ "$target" = all ]; then
  status=0
  for t in "${targets[@]}"; do "$0" "$t" "$secs" || status=1; done
  exit $status
fi
if [[ ! " ${targets[*]} " =~ " $target " ]]; then
  echo "$0: unknown target '$target' (known: ${targets[*]})" >&2
  exit 2
fi

# Seed inputs: the course's own files of the kind the target parses.
corpus="$here/corpus/$target"
mkdir -p "$corpus" "$here/artifacts/$target" "$here/logs"
case "$target" in
  regions_scan) cp "$root"/src/*.rs "$corpus"/ ;;
  page_directives) cp "$root"/chapters/*/chapter.md "$corpus"/ ;;
  claims_registry) cp "$root"/checks/*.json "$corpus"/ ;;
  chapter_toml) for f in "$root"/chapters/*/chapter.toml "$root"/tests/fixtures/chapters/*/chapter.toml; do cp "$f" "$corpus/$(basename "$(dirname "$f")").toml"; done ;;
  dataset_reader) printf '\001\001' >"$corpus/patch-info" ; printf '\000\001' >"$corpus/patch-data" ;;
esac

cd "$root"
cargo +nightly fuzz build --fuzz-dir "$here" --codegen-units 16 "$target" >"$here/logs/$target.build.log" 2>&1 || {
  tail -n 30 "$here/logs/$target.build.log" >&2
  echo "$0: building the fuzz target failed (log: $here/logs/$target.build.log)" >&2
  exit 2
}
bin="$here/target/x86_64-unknown-linux-gnu/release/$target"
if [ -n "$replay" ]; then
  exec "$bin" "$replay"
fi

before=$(find "$here/artifacts/$target" -type f | wc -l)
log="$here/logs/$target.log"
set +e
# -len_control=0: long inputs from the start (several patches per dataset input, whole files).
"$bin" "$corpus" -max_total_time="$secs" -print_final_stats=1 -rss_limit_mb=4096 -timeout=20 -len_control=0 \
  -artifact_prefix="$here/artifacts/$target/" >"$log" 2>&1
rc=$?
set -e
after=$(find "$here/artifacts/$target" -type f | wc -l)
execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
found=$((after - before))
echo "fuzz $target: ${execs:-?} executions in ${secs} s, $found findings (exit $rc; log $log)"
if [ "$found" -gt 0 ] || [ "$rc" -ne 0 ]; then
  grep -m 5 -E "panicked|ERROR|SUMMARY|Test unit written" "$log" >&2 || tail -n 20 "$log" >&2
  exit 1
fi
