#!/usr/bin/env bash
# Build the heater firmware (and the simavr harness) with Debian's toolchain:
#   apt-get install gcc-avr avr-libc arduino-core-avr      (firmware)
#   apt-get install simavr libsimavr-dev libelf-dev gcc    (harness, for the tests)
#
# usage: firmware/build.sh [BUILD_DIR]        (default: firmware/build)
# outputs in BUILD_DIR:
#   thermorust_heaters.elf/.hex        the firmware to flash (see docs/heater-link.md, avrdude)
#   thermorust_heaters_test.elf/.hex   the test build (adds TEST_HANG for the watchdog tests)
#   simavr_harness                     runs an .elf under simavr with UART0 on a pty
#   size.txt                           avr-size of both builds
# Environment: ARDUINO_AVR (default /usr/share/arduino/hardware/arduino/avr), NO_HARNESS=1.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${1:-$here/build}"
mkdir -p "$out/core"
out="$(cd "$out" && pwd)"
avr="${ARDUINO_AVR:-/usr/share/arduino/hardware/arduino/avr}"
core="$avr/cores/arduino"
variant="$avr/variants/mega"
for tool in avr-gcc avr-g++ avr-ar avr-objcopy avr-size; do
    command -v "$tool" >/dev/null || { echo "build.sh: $tool not found (apt-get install gcc-avr avr-libc)" >&2; exit 2; }
done
[ -f "$core/Arduino.h" ] || { echo "build.sh: no Arduino core at $core (apt-get install arduino-core-avr)" >&2; exit 2; }

mcu=(-mmcu=atmega2560 -DF_CPU=16000000L -DARDUINO=10807 -DARDUINO_AVR_MEGA2560 -DARDUINO_ARCH_AVR)
# GCC 5.4 (Debian's gcc-avr) lacks DECIMAL_DIG in <float.h> as the core uses it.
common=(-g -Os -ffunction-sections -fdata-sections -DDECIMAL_DIG=__DECIMAL_DIG__ "${mcu[@]}" -I"$core" -I"$variant")
cflags=(-std=gnu11 "${common[@]}")
cxxflags=(-std=gnu++11 -fpermissive -fno-exceptions -fno-threadsafe-statics "${common[@]}")

# The Arduino core, once (it does not depend on the sketch).
if [ ! -f "$out/core/core.a" ]; then
    objs=()
    for src in "$core"/*.c "$core"/*.cpp "$core"/*.S; do
        [ -f "$src" ] || continue
        obj="$out/core/$(basename "$src").o"
        case "$src" in
            *.c) avr-gcc -c -w "${cflags[@]}" "$src" -o "$obj" ;;
            *.cpp) avr-g++ -c -w "${cxxflags[@]}" "$src" -o "$obj" ;;
            *.S) avr-gcc -c -x assembler-with-cpp "${common[@]}" "$src" -o "$obj" ;;
        esac
        objs+=("$obj")
    done
    avr-ar rcs "$out/core/core.a.tmp" "${objs[@]}"
    mv "$out/core/core.a.tmp" "$out/core/core.a"
fi

sketch="$here/thermorust_heaters"
build_one() { # name extra-defines...
    local name="$1"; shift
    avr-g++ -c -x c++ -Wall -Wextra "${cxxflags[@]}" "$@" -I"$sketch" "$sketch/thermorust_heaters.ino" -o "$out/$name.o"
    avr-gcc -Os -g -Wl,--gc-sections "${mcu[@]}" -o "$out/$name.elf" "$out/$name.o" "$out/core/core.a" -lm
    avr-objcopy -O ihex -R .eeprom "$out/$name.elf" "$out/$name.hex"
}
build_one thermorust_heaters
build_one thermorust_heaters_test -DTHR_TEST_BUILD=1
avr-size --mcu=atmega2560 -C "$out/thermorust_heaters.elf" "$out/thermorust_heaters_test.elf" >"$out/size.txt" 2>/dev/null \
    || avr-size "$out/thermorust_heaters.elf" "$out/thermorust_heaters_test.elf" >"$out/size.txt"

if [ "${NO_HARNESS:-0}" != 1 ]; then
    cc="${CC:-cc}"
    simavr_flags="$(pkg-config --cflags --libs simavr 2>/dev/null || echo "-I/usr/include/simavr -lsimavr")"
    # shellcheck disable=SC2086
    "$cc" -O2 -Wall -Wextra -std=gnu11 -I"$sketch" "$here/sim/harness.c" -o "$out/simavr_harness" \
        $simavr_flags -lelf -lutil -lpthread
fi
echo "built in $out"
