/*
 * UART protocol v2 between the NUC and the thruster board: docs/protocol.md is the spec.
 *
 * Frame on the wire: 00 COBS(packet) 00, packet = version, msg_type, seq (u16 LE),
 * length N, N payload bytes, CRC-32/ISO-HDLC (u32 LE) over everything before it.
 * Portable C99, no hardware access, no allocation, no libc beyond <stdint.h>/<stddef.h>.
 */
#ifndef USV_PROTO_H
#define USV_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define PROTO_VERSION 2u
#define PROTO_MSG_COMMAND 0x01u
#define PROTO_MSG_TELEMETRY 0x81u

#define PROTO_HEADER_SIZE 5u
#define PROTO_CRC_SIZE 4u
#define PROTO_MAX_PAYLOAD 64u
#define PROTO_MAX_PACKET (PROTO_HEADER_SIZE + PROTO_MAX_PAYLOAD + PROTO_CRC_SIZE) /* 73 */
#define PROTO_MAX_BLOCK (PROTO_MAX_PACKET + 1u)                                 /* 74 */

#define PROTO_COMMAND_PAYLOAD 5u
#define PROTO_TELEMETRY_PAYLOAD 18u
#define PROTO_COMMAND_PACKET (PROTO_HEADER_SIZE + PROTO_COMMAND_PAYLOAD + PROTO_CRC_SIZE)     /* 14 */
#define PROTO_TELEMETRY_PACKET (PROTO_HEADER_SIZE + PROTO_TELEMETRY_PAYLOAD + PROTO_CRC_SIZE) /* 27 */
/* Wire bytes of one frame, both delimiters included. */
#define PROTO_COMMAND_FRAME (PROTO_COMMAND_PACKET + 3u)     /* 17 */
#define PROTO_TELEMETRY_FRAME (PROTO_TELEMETRY_PACKET + 3u) /* 30 */

#define PROTO_FLAG_ARM 0x01u

#define PROTO_FAULT_LINK_TIMEOUT 0x0001u
#define PROTO_FAULT_NOT_ARMED 0x0002u
#define PROTO_FAULT_UNDERVOLTAGE 0x0004u
#define PROTO_FAULT_PWM_CLAMPED 0x0008u
#define PROTO_FAULT_RX_ERROR 0x0010u

/* Message types a decoder returns (accept mask bits). */
#define PROTO_ACCEPT_COMMAND 0x01u
#define PROTO_ACCEPT_TELEMETRY 0x02u

typedef struct {
    uint16_t seq;
    uint16_t pwm_left;  /* [us] */
    uint16_t pwm_right; /* [us] */
    uint8_t flags;      /* bit 0 ARM; reserved bits are kept as received, ignored by the logic */
} proto_command_t;

typedef struct {
    uint16_t seq;
    uint16_t echo_seq;
    uint16_t pwm_left;  /* [us] */
    uint16_t pwm_right; /* [us] */
    uint16_t faults;
    uint16_t watchdog_trips;
    uint16_t rx_errors;
    uint32_t uptime_ms;
    uint16_t supply_mv; /* 0 = not measured */
} proto_telemetry_t;

typedef struct {
    uint8_t msg_type; /* PROTO_MSG_COMMAND or PROTO_MSG_TELEMETRY */
    union {
        proto_command_t command;
        proto_telemetry_t telemetry;
    } u;
} proto_frame_t;

/* Counters, named as protocol.py's DecoderStats. */
typedef struct {
    uint32_t frames;
    uint32_t framing_errors;
    uint32_t length_errors;
    uint32_t crc_errors;
    uint32_t version_errors;
    uint32_t overruns;
    uint32_t unknown_types;
    uint32_t unexpected_types;
    uint32_t duplicates;
    uint32_t gaps;
    uint32_t frames_missed;
    uint32_t timeouts;
    uint32_t bytes_in;
    uint32_t bytes_discarded;
} proto_stats_t;

/* What the MCU counts in telemetry's rx_errors: framing, length, CRC, version errors and overruns. */
uint32_t proto_stats_rx_errors(const proto_stats_t *s);

/* Streaming decoder: one byte at a time, time in ms (any wrapping u32 clock). */
typedef struct {
    uint8_t buf[PROTO_MAX_BLOCK];
    uint8_t len;
    uint8_t hunting;     /* after an overrun: drop bytes up to the next delimiter */
    uint8_t accept;      /* PROTO_ACCEPT_* mask */
    uint8_t have_last_rx;
    uint8_t have_seq[2]; /* [0] command, [1] telemetry */
    uint16_t last_seq[2];
    uint32_t last_rx_ms;
    uint32_t interbyte_timeout_ms;
    proto_stats_t stats;
} proto_decoder_t;

uint32_t proto_crc32(const uint8_t *p, size_t n);
uint32_t proto_crc32_update(uint32_t crc, const uint8_t *p, size_t n); /* running: start with 0 */

/* COBS as in docs/protocol.md. encode: dst needs n + 1 + n/254 bytes; returns the stuffed length. */
size_t proto_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst);
/* decode: dst needs n bytes; returns the packet length, or -1 on a zero byte or a code past the end. */
int proto_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst);

/* Whole wire frames (both delimiters); out needs PROTO_COMMAND_FRAME / PROTO_TELEMETRY_FRAME bytes.
 * version is PROTO_VERSION except in tests. Return the bytes written. */
size_t proto_encode_command(const proto_command_t *c, uint8_t version, uint8_t *out);
size_t proto_encode_telemetry(const proto_telemetry_t *t, uint8_t version, uint8_t *out);

void proto_decoder_init(proto_decoder_t *d, uint32_t interbyte_timeout_ms, uint8_t accept);
/* Drop buffered bytes and forget the last sequence numbers (after a reconnect); counters are kept. */
void proto_decoder_reset(proto_decoder_t *d);
/* Drop a partial block whose last byte is older than the inter-byte timeout. */
void proto_decoder_poll(proto_decoder_t *d, uint32_t now_ms);
/* Feed one received byte; returns 1 and fills *out when it completes an accepted frame, else 0. */
int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, uint32_t now_ms, proto_frame_t *out);

#endif
