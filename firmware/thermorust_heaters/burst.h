/*
 * burst.h: the burst-firing schedule (time proportioning in whole mains half-cycles).
 *
 * The firmware counts half-cycle slots s = 0, 1, 2, ... (10 ms at 50 Hz, 8.333 ms at 60 Hz).
 * With a window of N slots and level L (0..255), heater h is on for
 *     n = (L * N + 127) / 255            (level/255 of the window, rounded to a whole slot)
 * slots of every window, spread evenly (Bresenham): at position k of its window, heater h is on iff
 *     floor((k + 1) * n / N) > floor(k * n / N),   k = (s + N - offset_h) mod N,
 *     offset_h = (h * N) / THR_N_HEATERS          (window phases staggered across heaters).
 * Every N consecutive slots of heater h hold exactly n on-slots, so the on-fraction per window
 * is within half a slot of L/255. The comparison is "on while the position is inside the on-part",
 * not the reverse (the Arduino PID relay example gets that backwards).
 *
 * python/thermorust/rig/burst.py is the host's copy of this definition; tests/rig compare it to
 * the pins of the real firmware under simavr.
 */
#ifndef THERMORUST_BURST_H
#define THERMORUST_BURST_H

#include <stdint.h>

static inline uint16_t thr_burst_on_slots(uint8_t level, uint16_t window) {
    return (uint16_t)(((uint32_t)level * window + 127u) / 255u);
}

static inline uint16_t thr_burst_offset(uint8_t heater, uint8_t n_heaters, uint16_t window) {
    return (uint16_t)(((uint32_t)heater * window) / n_heaters);
}

/* position: k in 0..window-1; on_slots: n from thr_burst_on_slots. */
static inline uint8_t thr_burst_is_on(uint16_t position, uint16_t on_slots, uint16_t window) {
    uint32_t a = ((uint32_t)position * on_slots) / window;
    uint32_t b = ((uint32_t)(position + 1u) * on_slots) / window;
    return b > a;
}

#endif
