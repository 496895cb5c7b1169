/*
 * thermorust_heaters: the heater side of the thermorust rig.
 *
 * Arduino Mega 2560, 15 zero-cross SSRs (pins in pins.h), commanded by the host over USB serial
 * with COBS-framed, CRC-checked binary frames (protocol.h, docs/heater-link.md). Each heater is
 * time-proportioned in whole mains half-cycles (burst.h).
 *
 * Heaters are off: at boot (pins driven low from .init3, before the C runtime's own setup), after
 * host silence longer than the configured timeout, after any malformed, unknown or bad-CRC frame
 * (levels forgotten until the host sends new ones), on STOP, when the main loop stalls (a timer
 * interrupt forces the pins low after THR_STALL_MS) and on any hang (the AVR watchdog resets the
 * chip after THR_WATCHDOG_MS; the reset releases every pin). Software is not the last line of
 * defence: the rig needs a hardwired over-temperature limit and e-stop upstream of the SSRs.
 *
 * Build: firmware/build.sh (Debian gcc-avr, avr-libc, arduino-core-avr) or the Arduino IDE.
 * THR_TEST_BUILD=1 adds the TEST_HANG command, for the watchdog tests only.
 */
#include <Arduino.h>
#include <avr/io.h>
#include <avr/interrupt.h>
#include <avr/wdt.h>
#include <util/atomic.h>
#include <util/crc16.h>

#include "protocol.h"
#include "pins.h"
#include "burst.h"

#ifndef THR_TEST_BUILD
#define THR_TEST_BUILD 0
#endif

/* ---- state that survives a watchdog reset (not a power cycle) ---- */
#define THR_NOINIT_MAGIC 0x7E57u
#define THR_STALL_MARK 0xA5u
struct NoInit {
    uint16_t magic;
    uint16_t watchdog_trips;
    uint8_t stall_mark;
};
static NoInit noinit __attribute__((section(".noinit")));
static uint8_t reset_flags __attribute__((section(".noinit")));

#define HEATER_OFF(i, apin, port, bit) PORT##port &= (uint8_t) ~_BV(bit);
#define HEATER_OUTPUT(i, apin, port, bit) DDR##port |= _BV(bit);

/* Runs before the C runtime initialises .data/.bss and before init(): pins low and outputs, the
 * reset cause saved, the watchdog left by a watchdog reset (16 ms, still armed) disabled. */
extern "C" void thr_early_init(void) __attribute__((naked, used, section(".init3")));
extern "C" void thr_early_init(void) {
    THR_HEATER_PINS(HEATER_OFF)
    THR_HEATER_PINS(HEATER_OUTPUT)
    reset_flags = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

/* ---- link state ---- */
static uint8_t levels[THR_N_HEATERS];
static uint16_t on_slots[THR_N_HEATERS];
static uint16_t offsets[THR_N_HEATERS];
static uint16_t silence_ms = THR_DEFAULT_SILENCE_MS;
static uint16_t window = THR_DEFAULT_WINDOW;
static uint8_t mains_hz = THR_DEFAULT_MAINS_HZ;
static uint8_t off_reason = THR_OFF_BOOT;
static uint8_t last_error = THR_ERR_NONE;
static uint32_t frames_ok = 0;
static uint32_t frames_rejected = 0;
static uint32_t last_rx_ms = 0;

static uint32_t slot = 0;
static uint32_t slot_start_us = 0;
static uint16_t slot_frac = 0;

static uint8_t rx_buf[THR_MAX_ENCODED];
static uint8_t rx_len = 0;
static bool rx_oversize = false;

static volatile uint8_t stall_ms = 0;
static volatile bool stalled = false;

/* Timer0 compare A fires once per Timer0 period (1.024 ms) next to Arduino's millis() overflow
 * interrupt. If loop() has not cleared stall_ms for THR_STALL_MS, force every heater pin low. */
ISR(TIMER0_COMPA_vect) {
    if (stall_ms < 255) stall_ms++;
    if (stall_ms >= THR_STALL_MS && !stalled) {
        THR_HEATER_PINS(HEATER_OFF)
        stalled = true;
        noinit.stall_mark = THR_STALL_MARK;
    }
}

static void recompute_schedule() {
    for (uint8_t h = 0; h < THR_N_HEATERS; h++) {
        on_slots[h] = thr_burst_on_slots(levels[h], window);
        offsets[h] = thr_burst_offset(h, THR_N_HEATERS, window);
    }
}

static void apply_outputs() {
    uint16_t base = (uint16_t)(slot % window);
    bool on[THR_N_HEATERS];
    for (uint8_t h = 0; h < THR_N_HEATERS; h++) {
        uint16_t position = (uint16_t)((base + window - offsets[h]) % window);
        on[h] = on_slots[h] != 0 && thr_burst_is_on(position, on_slots[h], window);
    }
#define HEATER_APPLY(i, apin, port, bit) \
    if (on[i]) PORT##port |= _BV(bit);   \
    else PORT##port &= (uint8_t) ~_BV(bit);
    THR_HEATER_PINS(HEATER_APPLY)
#undef HEATER_APPLY
}

static void all_off(uint8_t reason) {
    for (uint8_t h = 0; h < THR_N_HEATERS; h++) levels[h] = 0;
    recompute_schedule();
    apply_outputs();
    off_reason = reason;
}

/* ---- framing ---- */
static uint16_t crc16(const uint8_t* data, uint8_t len) {
    uint16_t crc = 0xFFFF; /* CRC-16/CCITT-FALSE: xmodem update from 0xFFFF */
    for (uint8_t i = 0; i < len; i++) crc = _crc_xmodem_update(crc, data[i]);
    return crc;
}

static void put_u16(uint8_t* p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t* p, uint32_t v) {
    for (uint8_t i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}

static void send_frame(uint8_t seq, uint8_t type, const uint8_t* payload, uint8_t len) {
    uint8_t raw[THR_HEADER_LEN + THR_STATUS_LEN + THR_CRC_LEN];
    uint8_t n = 0;
    raw[n++] = THR_PROTOCOL_VERSION;
    raw[n++] = seq;
    raw[n++] = type;
    for (uint8_t i = 0; i < len; i++) raw[n++] = payload[i];
    uint16_t crc = crc16(raw, n);
    raw[n++] = (uint8_t)(crc >> 8);
    raw[n++] = (uint8_t)crc;
    /* COBS encode: one code byte per run of up to 254 non-zero bytes. */
    uint8_t out[sizeof(raw) + 2];
    uint8_t code_at = 0, o = 1, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (raw[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = raw[i];
            code++;
        }
    }
    out[code_at] = code;
    Serial.write(out, o);
    Serial.write((uint8_t)0);
}

static void send_ack(uint8_t seq, uint8_t acked) {
    uint8_t p[THR_ACK_LEN];
    p[0] = acked;
    p[1] = off_reason;
    p[2] = last_error;
    put_u32(p + 3, millis());
    send_frame(seq, THR_REPLY_ACK, p, sizeof(p));
}

static void send_version(uint8_t seq) {
    uint8_t p[THR_VERSION_LEN] = {THR_PROTOCOL_VERSION, THR_FIRMWARE_MAJOR, THR_FIRMWARE_MINOR, THR_FIRMWARE_PATCH,
                                  THR_N_HEATERS,        THR_TEST_BUILD,     THR_MAX_ENCODED};
    send_frame(seq, THR_REPLY_VERSION, p, sizeof(p));
}

static void send_status(uint8_t seq) {
    uint8_t p[THR_STATUS_LEN];
    for (uint8_t h = 0; h < THR_N_HEATERS; h++) p[h] = levels[h];
    put_u32(p + 15, millis());
    put_u32(p + 19, frames_ok);
    put_u32(p + 23, frames_rejected);
    put_u16(p + 27, noinit.watchdog_trips);
    p[29] = last_error;
    p[30] = off_reason;
    p[31] = reset_flags;
    put_u16(p + 32, silence_ms);
    put_u16(p + 34, window);
    p[36] = mains_hz;
    uint32_t s;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { s = slot; }
    put_u32(p + 37, s);
    send_frame(seq, THR_REPLY_STATUS, p, sizeof(p));
}

/* Any invalid frame: heaters off (levels forgotten), counted, answered with a nack. */
static void reject(uint8_t seq, uint8_t type, uint8_t error) {
    all_off(THR_OFF_ERROR);
    last_error = error;
    frames_rejected++;
    uint8_t p[THR_NACK_LEN] = {error, type};
    send_frame(seq, THR_REPLY_NACK, p, sizeof(p));
}

static uint16_t get_u16(const uint8_t* p) { return (uint16_t)p[0] | ((uint16_t)p[1] << 8); }

static void handle_frame(uint8_t* enc, uint8_t len) {
    /* COBS decode in place (the output never runs ahead of the input). */
    uint8_t* dec = enc;
    uint8_t n = 0, i = 0;
    while (i < len) {
        uint8_t code = enc[i++];
        if ((uint16_t)i + code - 1 > len) {
            reject(0, 0, THR_ERR_MALFORMED);
            return;
        }
        for (uint8_t j = 1; j < code; j++) dec[n++] = enc[i++];
        if (code < 0xFF && i < len) dec[n++] = 0;
    }
    uint8_t seq = n >= 2 ? dec[1] : 0;
    if (n < THR_HEADER_LEN + THR_CRC_LEN) {
        reject(seq, 0, THR_ERR_MALFORMED);
        return;
    }
    uint16_t crc = ((uint16_t)dec[n - 2] << 8) | dec[n - 1];
    if (crc16(dec, n - THR_CRC_LEN) != crc) {
        reject(seq, 0, THR_ERR_BAD_CRC);
        return;
    }
    uint8_t type = dec[2];
    const uint8_t* payload = dec + THR_HEADER_LEN;
    uint8_t plen = n - THR_HEADER_LEN - THR_CRC_LEN;
    if (dec[0] != THR_PROTOCOL_VERSION && type != THR_CMD_HELLO) {
        reject(seq, type, THR_ERR_BAD_VERSION);
        return;
    }
    uint8_t want;
    switch (type) {
        case THR_CMD_HELLO:
        case THR_CMD_GET_STATUS:
        case THR_CMD_KEEPALIVE:
        case THR_CMD_STOP: want = 0; break;
        case THR_CMD_SET_LEVELS: want = THR_N_HEATERS; break;
        case THR_CMD_CONFIGURE: want = THR_CONFIGURE_LEN; break;
#if THR_TEST_BUILD
        case THR_CMD_TEST_HANG: want = 1; break;
#endif
        default: reject(seq, type, THR_ERR_UNKNOWN_COMMAND); return;
    }
    if (plen != want) {
        reject(seq, type, THR_ERR_BAD_LENGTH);
        return;
    }
    if (type == THR_CMD_CONFIGURE) {
        uint16_t t = get_u16(payload), w = get_u16(payload + 2);
        uint8_t hz = payload[4];
        if (t < THR_MIN_SILENCE_MS || t > THR_MAX_SILENCE_MS || w < THR_MIN_WINDOW || w > THR_MAX_WINDOW ||
            (hz != 50 && hz != 60)) {
            reject(seq, type, THR_ERR_BAD_ARGUMENT);
            return;
        }
        silence_ms = t;
        window = w;
        mains_hz = hz;
        recompute_schedule();
        apply_outputs();
    }
    frames_ok++;
    last_rx_ms = millis();
    switch (type) {
        case THR_CMD_HELLO: send_version(seq); break;
        case THR_CMD_GET_STATUS: send_status(seq); break;
        case THR_CMD_SET_LEVELS:
            for (uint8_t h = 0; h < THR_N_HEATERS; h++) levels[h] = payload[h];
            off_reason = THR_OFF_NONE;
            recompute_schedule();
            apply_outputs();
            send_ack(seq, type);
            break;
        case THR_CMD_STOP:
            all_off(THR_OFF_STOP);
            send_ack(seq, type);
            break;
#if THR_TEST_BUILD
        case THR_CMD_TEST_HANG:
            send_ack(seq, type);
            Serial.flush();
            if (payload[0]) cli();
            for (;;) {
            }
#endif
        default: send_ack(seq, type); break; /* KEEPALIVE, CONFIGURE */
    }
}

static void on_byte(uint8_t b) {
    if (b == 0) {
        if (rx_oversize) {
            reject(0, 0, THR_ERR_OVERSIZE);
        } else if (rx_len > 0) {
            handle_frame(rx_buf, rx_len);
        } /* an empty frame (two delimiters in a row) is ignored: hosts send one to resynchronise */
        rx_len = 0;
        rx_oversize = false;
    } else if (rx_len < THR_MAX_ENCODED) {
        rx_buf[rx_len++] = b;
    } else {
        rx_oversize = true;
    }
}

static void advance_slots() {
    uint16_t period = (uint16_t)(500000UL / mains_hz);
    uint8_t rem = (uint8_t)(500000UL % mains_hz);
    uint8_t guard = 0;
    for (;;) {
        uint16_t len = period + (slot_frac + rem >= mains_hz ? 1 : 0);
        if ((uint32_t)(micros() - slot_start_us) < len || guard++ >= 4) break;
        slot_start_us += len;
        slot_frac = (uint16_t)(slot_frac + rem);
        if (slot_frac >= mains_hz) slot_frac = (uint16_t)(slot_frac - mains_hz);
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { slot++; }
        apply_outputs();
    }
}

void setup() {
    bool power_on = (reset_flags & (_BV(PORF) | _BV(BORF))) != 0;
    if (noinit.magic != THR_NOINIT_MAGIC || power_on) {
        noinit.magic = THR_NOINIT_MAGIC;
        noinit.watchdog_trips = 0;
    } else if ((reset_flags & _BV(WDRF)) || noinit.stall_mark == THR_STALL_MARK) {
        noinit.watchdog_trips++;
        off_reason = THR_OFF_WATCHDOG;
    }
    noinit.stall_mark = 0;
    all_off(off_reason);
    Serial.begin(THR_BAUD);
    OCR0A = 0x80;
    TIMSK0 |= _BV(OCIE0A);
    wdt_enable(WDTO_250MS);
    slot_start_us = micros();
}

void loop() {
    wdt_reset();
    stall_ms = 0;
    if (stalled) {
        /* the stall interrupt forced the pins low; the levels go too and the host must resend them */
        stalled = false;
        noinit.stall_mark = 0;
        last_error = THR_ERR_LOOP_STALL;
        all_off(THR_OFF_ERROR);
    }
    uint8_t budget = 32;
    while (budget-- && Serial.available() > 0) on_byte((uint8_t)Serial.read());
    if (off_reason == THR_OFF_NONE && (uint32_t)(millis() - last_rx_ms) > silence_ms) all_off(THR_OFF_SILENCE);
    advance_slots();
}
