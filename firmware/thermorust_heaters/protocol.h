/*
 * protocol.h: the heater link's constants, the firmware's half of the protocol.
 *
 * The byte layout is described in docs/heater-link.md. The Python side
 * (python/thermorust/rig/protocol.py) defines the same names; tests/rig parse this file and
 * compare, so a change here without the matching Python change fails the tests.
 *
 * Frame (before COBS):  version u8 | seq u8 | type u8 | payload ... | crc16 (big endian)
 * crc16 = CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout) over every
 * byte before it. On the wire: COBS(frame) followed by one 0x00 delimiter.
 * Multi-byte payload fields are little endian.
 */
#ifndef THERMORUST_PROTOCOL_H
#define THERMORUST_PROTOCOL_H

#define THR_PROTOCOL_VERSION 1
#define THR_FIRMWARE_MAJOR 0
#define THR_FIRMWARE_MINOR 1
#define THR_FIRMWARE_PATCH 0

#define THR_N_HEATERS 15
#define THR_BAUD 115200
/* Longest COBS-encoded frame the firmware accepts, delimiter excluded. Longer: nack OVERSIZE. */
#define THR_MAX_ENCODED 64
#define THR_HEADER_LEN 3
#define THR_CRC_LEN 2

/* Commands, host -> firmware. */
#define THR_CMD_HELLO 0x01      /* no payload; answered with VERSION whatever the header version */
#define THR_CMD_SET_LEVELS 0x02 /* 15 x u8 level 0..255 */
#define THR_CMD_GET_STATUS 0x03 /* no payload; answered with STATUS */
#define THR_CMD_KEEPALIVE 0x04  /* no payload */
#define THR_CMD_STOP 0x05       /* no payload; all levels 0 */
#define THR_CMD_CONFIGURE 0x06  /* silence_timeout_ms u16, window_halfcycles u16, mains_hz u8 */
#define THR_CMD_TEST_HANG 0x7E  /* test build only: u8 mode (0 loop spin, 1 spin with interrupts off) */

/* Replies, firmware -> host. The header echoes the command's sequence number. */
#define THR_REPLY_ACK 0x80     /* acked_type u8, off_reason u8, last_error u8, uptime_ms u32 */
#define THR_REPLY_NACK 0x81    /* error u8, offending type u8 (0 when unknown) */
#define THR_REPLY_VERSION 0x82 /* protocol u8, fw major u8, minor u8, patch u8, n_heaters u8, test_build u8, max_encoded u8 */
#define THR_REPLY_STATUS 0x83  /* see THR_STATUS_LEN and docs/heater-link.md */

#define THR_ACK_LEN 7
#define THR_NACK_LEN 2
#define THR_VERSION_LEN 7
#define THR_STATUS_LEN 41
#define THR_CONFIGURE_LEN 5

/* Error codes (NACK payload, last_error). */
#define THR_ERR_NONE 0
#define THR_ERR_MALFORMED 1   /* COBS decode failed or frame shorter than header + CRC */
#define THR_ERR_BAD_CRC 2
#define THR_ERR_BAD_VERSION 3
#define THR_ERR_UNKNOWN_COMMAND 4
#define THR_ERR_BAD_LENGTH 5  /* payload length wrong for the command */
#define THR_ERR_BAD_ARGUMENT 6
#define THR_ERR_OVERSIZE 7    /* more than THR_MAX_ENCODED bytes before a delimiter */
#define THR_ERR_RX_OVERRUN 8  /* the serial receive buffer overflowed */
#define THR_ERR_LOOP_STALL 9  /* the main loop stalled; outputs were forced off */

/* Why the heaters are off (or THR_OFF_NONE while levels are being applied). */
#define THR_OFF_NONE 0
#define THR_OFF_BOOT 1
#define THR_OFF_SILENCE 2
#define THR_OFF_STOP 3
#define THR_OFF_ERROR 4
#define THR_OFF_WATCHDOG 5  /* booted after a watchdog reset */

/* Defaults and limits of CONFIGURE. */
#define THR_DEFAULT_SILENCE_MS 3000
#define THR_MIN_SILENCE_MS 100
#define THR_MAX_SILENCE_MS 60000
#define THR_DEFAULT_WINDOW 255 /* half-cycles: 2.55 s at 50 Hz, one half-cycle per level step */
#define THR_MIN_WINDOW 10
#define THR_MAX_WINDOW 2550
#define THR_DEFAULT_MAINS_HZ 50

/* Hardware watchdog (reset mode) and the software stall detector. */
#define THR_WATCHDOG_MS 250
#define THR_STALL_MS 60

#endif
