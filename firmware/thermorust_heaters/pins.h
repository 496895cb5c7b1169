/*
 * pins.h: the one pin table. Heater i drives the SSR on Arduino Mega digital pin
 * THR_PIN_ARDUINO, which is bit THR_PIN_BIT of port THR_PIN_PORT of the ATmega2560.
 * The two AC circuits of the rig (8 and 7 heaters) are heaters 0..7 and 8..14.
 *
 * X-macro: HEATER(index, arduino_pin, port_letter, bit). The firmware uses the port and bit for
 * direct, atomic writes; the simulator harness (firmware/sim/harness.c) includes this file to
 * know which pins to watch; tests/rig checks the table against the Mega variant's pin map.
 */
#ifndef THERMORUST_PINS_H
#define THERMORUST_PINS_H

#define THR_HEATER_PINS(HEATER) \
    HEATER(0, 22, A, 0)         \
    HEATER(1, 23, A, 1)         \
    HEATER(2, 24, A, 2)         \
    HEATER(3, 25, A, 3)         \
    HEATER(4, 26, A, 4)         \
    HEATER(5, 27, A, 5)         \
    HEATER(6, 28, A, 6)         \
    HEATER(7, 29, A, 7)         \
    HEATER(8, 37, C, 0)         \
    HEATER(9, 36, C, 1)         \
    HEATER(10, 35, C, 2)        \
    HEATER(11, 34, C, 3)        \
    HEATER(12, 33, C, 4)        \
    HEATER(13, 32, C, 5)        \
    HEATER(14, 31, C, 6)

#endif
