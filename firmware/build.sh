#!/usr/bin/env bash
# Build the pod firmware (firmware/pod-fw) in release for both chips and write the UF2 images:
#   firmware/target/uf2/pod-fw-rp2350.uf2   (Pico 2, family id 0xe48bff59)
#   firmware/target/uf2/pod-fw-rp2040.uf2   (Pico,   family id 0xe48bff56)
# Prints each image's flash range and size, and the build time. Usage: firmware/build.sh
set -euo pipefail

FIRMWARE_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
OUT_DIR="$FIRMWARE_DIR/target/uf2"
mkdir -p "$OUT_DIR"

# The thumb targets come with rustup; add the missing ones rather than fail halfway.
if command -v rustup >/dev/null 2>&1; then
    installed="$(rustup target list --installed)"
    for target in thumbv8m.main-none-eabihf thumbv6m-none-eabi; do
        grep -qx "$target" <<<"$installed" || rustup target add "$target"
    done
fi

# pod-fw only builds for the thumb targets; its dependency-free logic is tested on the host.
sample_clock_test="$FIRMWARE_DIR/target/pod-fw-host-tests/sample_clock"
mkdir -p "$(dirname "$sample_clock_test")"
rustc --edition 2021 --test -O "$FIRMWARE_DIR/pod-fw/src/sample_clock.rs" -o "$sample_clock_test"
"$sample_clock_test" --quiet

# The converter is a host binary of the firmware workspace.
(cd "$FIRMWARE_DIR" && cargo build -p uf2 --release --quiet)

build_image() {
    local family="$1" target="$2"
    local started elf uf2
    started=$(date +%s)
    # Run from pod-fw: its .cargo/config.toml carries the linker scripts.
    (cd "$FIRMWARE_DIR/pod-fw" &&
        cargo build --release --no-default-features --features "$family" --target "$target")
    elf="$FIRMWARE_DIR/pod-fw/target/$target/release/pod-fw"
    uf2="$OUT_DIR/pod-fw-$family.uf2"
    (cd "$FIRMWARE_DIR" && cargo run -p uf2 --release --quiet -- --family "$family" "$elf" "$uf2")
    echo "$family: built in $(( $(date +%s) - started )) s"
}

build_image rp2350 thumbv8m.main-none-eabihf
build_image rp2040 thumbv6m-none-eabi
ls -l "$OUT_DIR"/pod-fw-*.uf2
