/* UART protocol v2: CRC-32, COBS, frame encoder and streaming decoder (docs/protocol.md). */
#include "proto.h"

/* CRC-32/ISO-HDLC, reflected poly 0xEDB88320, 16-entry nibble table (64 bytes of flash). */
static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
    0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu,
};

uint32_t proto_crc32_update(uint32_t crc, const uint8_t *p, size_t n)
{
    crc = ~crc;
    while (n--) {
        crc ^= *p++;
        crc = (crc >> 4) ^ crc_nibble[crc & 0x0Fu];
        crc = (crc >> 4) ^ crc_nibble[crc & 0x0Fu];
    }
    return ~crc;
}

uint32_t proto_crc32(const uint8_t *p, size_t n)
{
    return proto_crc32_update(0u, p, n);
}

size_t proto_cobs_encode(const uint8_t *src, size_t n, uint8_t *dst)
{
    size_t code_at = 0, out = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (src[i] == 0) {
            dst[code_at] = code;
            code_at = out++;
            code = 1;
        } else {
            dst[out++] = src[i];
            if (++code == 0xFF) {
                dst[code_at] = code;
                code_at = out++;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    return out;
}

int proto_cobs_decode(const uint8_t *src, size_t n, uint8_t *dst)
{
    size_t i = 0, out = 0;
    while (i < n) {
        uint8_t code = src[i];
        if (code == 0 || i + code > n)
            return -1;
        for (size_t k = 1; k < code; k++) {
            if (src[i + k] == 0)
                return -1;
            dst[out++] = src[i + k];
        }
        i += code;
        if (code != 0xFF && i < n)
            dst[out++] = 0;
    }
    return (int)out;
}

static void put16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put32(uint8_t *p, uint32_t v)
{
    put16(p, (uint16_t)v);
    put16(p + 2, (uint16_t)(v >> 16));
}

static uint16_t get16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)get16(p) | ((uint32_t)get16(p + 2) << 16);
}

/* Header + payload already in pkt[0 .. 4+N]: append the CRC, stuff, delimit. */
static size_t finish_frame(uint8_t *pkt, size_t payload_len, uint8_t *out)
{
    size_t body = PROTO_HEADER_SIZE + payload_len;
    put32(pkt + body, proto_crc32(pkt, body));
    out[0] = 0;
    size_t n = proto_cobs_encode(pkt, body + PROTO_CRC_SIZE, out + 1);
    out[n + 1] = 0;
    return n + 2;
}

static void header(uint8_t *pkt, uint8_t version, uint8_t type, uint16_t seq, uint8_t len)
{
    pkt[0] = version;
    pkt[1] = type;
    put16(pkt + 2, seq);
    pkt[4] = len;
}

size_t proto_encode_command(const proto_command_t *c, uint8_t version, uint8_t *out)
{
    uint8_t pkt[PROTO_COMMAND_PACKET];
    header(pkt, version, PROTO_MSG_COMMAND, c->seq, PROTO_COMMAND_PAYLOAD);
    put16(pkt + 5, c->pwm_left);
    put16(pkt + 7, c->pwm_right);
    pkt[9] = c->flags;
    return finish_frame(pkt, PROTO_COMMAND_PAYLOAD, out);
}

size_t proto_encode_telemetry(const proto_telemetry_t *t, uint8_t version, uint8_t *out)
{
    uint8_t pkt[PROTO_TELEMETRY_PACKET];
    header(pkt, version, PROTO_MSG_TELEMETRY, t->seq, PROTO_TELEMETRY_PAYLOAD);
    put16(pkt + 5, t->echo_seq);
    put16(pkt + 7, t->pwm_left);
    put16(pkt + 9, t->pwm_right);
    put16(pkt + 11, t->faults);
    put16(pkt + 13, t->watchdog_trips);
    put16(pkt + 15, t->rx_errors);
    put32(pkt + 17, t->uptime_ms);
    put16(pkt + 21, t->supply_mv);
    return finish_frame(pkt, PROTO_TELEMETRY_PAYLOAD, out);
}

uint32_t proto_stats_rx_errors(const proto_stats_t *s)
{
    return s->framing_errors + s->length_errors + s->crc_errors + s->version_errors + s->overruns;
}

void proto_decoder_init(proto_decoder_t *d, uint32_t interbyte_timeout_ms, uint8_t accept)
{
    uint8_t *p = (uint8_t *)d;
    for (size_t i = 0; i < sizeof *d; i++)
        p[i] = 0;
    d->interbyte_timeout_ms = interbyte_timeout_ms;
    d->accept = accept;
}

void proto_decoder_reset(proto_decoder_t *d)
{
    d->len = 0;
    d->hunting = 0;
    d->have_last_rx = 0;
    d->have_seq[0] = d->have_seq[1] = 0;
}

void proto_decoder_poll(proto_decoder_t *d, uint32_t now_ms)
{
    if (d->have_last_rx && (uint32_t)(now_ms - d->last_rx_ms) > d->interbyte_timeout_ms) {
        if (d->len) {
            d->stats.timeouts++;
            d->stats.bytes_discarded += d->len;
            d->len = 0;
        }
        d->hunting = 0; /* after a silence the next byte most likely starts a frame */
    }
}

static void reject(proto_decoder_t *d, uint32_t *counter)
{
    (*counter)++;
    d->stats.bytes_discarded += d->len;
}

/* Judge the buffered block (d->len > 0, no zero in it): 1 and *out if accepted. */
static int judge_block(proto_decoder_t *d, proto_frame_t *out)
{
    uint8_t pkt[PROTO_MAX_BLOCK];
    int n = proto_cobs_decode(d->buf, d->len, pkt);
    if (n < 0) {
        reject(d, &d->stats.framing_errors);
        return 0;
    }
    /* Length: at least header + CRC, at most the longest packet, and exactly 9 + length. */
    if (n < (int)(PROTO_HEADER_SIZE + PROTO_CRC_SIZE) || n > (int)PROTO_MAX_PACKET ||
        pkt[4] != (uint8_t)(n - (int)(PROTO_HEADER_SIZE + PROTO_CRC_SIZE))) {
        reject(d, &d->stats.length_errors);
        return 0;
    }
    size_t body = (size_t)n - PROTO_CRC_SIZE;
    if (proto_crc32(pkt, body) != get32(pkt + body)) {
        reject(d, &d->stats.crc_errors);
        return 0;
    }
    /* Past the CRC the bytes are what some sender sent; now: do we understand it? */
    if (pkt[0] != PROTO_VERSION) {
        reject(d, &d->stats.version_errors);
        return 0;
    }
    uint8_t type = pkt[1];
    int idx;
    uint8_t expected, accept_bit;
    if (type == PROTO_MSG_COMMAND) {
        idx = 0;
        expected = PROTO_COMMAND_PAYLOAD;
        accept_bit = PROTO_ACCEPT_COMMAND;
    } else if (type == PROTO_MSG_TELEMETRY) {
        idx = 1;
        expected = PROTO_TELEMETRY_PAYLOAD;
        accept_bit = PROTO_ACCEPT_TELEMETRY;
    } else {
        d->stats.unknown_types++; /* a newer sender's type: skipped, not an error */
        return 0;
    }
    if (pkt[4] != expected) {
        reject(d, &d->stats.length_errors);
        return 0;
    }
    if (!(d->accept & accept_bit)) {
        d->stats.unexpected_types++;
        return 0;
    }
    uint16_t seq = get16(pkt + 2);
    if (d->have_seq[idx]) {
        uint16_t step = (uint16_t)(seq - d->last_seq[idx]);
        if (step == 0) {
            d->stats.duplicates++;
            return 0;
        }
        if (step != 1) {
            d->stats.gaps++;
            if (step < 0x8000u)
                d->stats.frames_missed += (uint32_t)step - 1u;
        }
    }
    d->have_seq[idx] = 1;
    d->last_seq[idx] = seq;
    d->stats.frames++;
    const uint8_t *p = pkt + PROTO_HEADER_SIZE;
    out->msg_type = type;
    if (idx == 0) {
        out->u.command.seq = seq;
        out->u.command.pwm_left = get16(p);
        out->u.command.pwm_right = get16(p + 2);
        out->u.command.flags = p[4];
    } else {
        proto_telemetry_t *t = &out->u.telemetry;
        t->seq = seq;
        t->echo_seq = get16(p);
        t->pwm_left = get16(p + 2);
        t->pwm_right = get16(p + 4);
        t->faults = get16(p + 6);
        t->watchdog_trips = get16(p + 8);
        t->rx_errors = get16(p + 10);
        t->uptime_ms = get32(p + 12);
        t->supply_mv = get16(p + 16);
    }
    return 1;
}

int proto_decoder_feed(proto_decoder_t *d, uint8_t byte, uint32_t now_ms, proto_frame_t *out)
{
    proto_decoder_poll(d, now_ms);
    d->stats.bytes_in++;
    d->have_last_rx = 1;
    d->last_rx_ms = now_ms;
    if (byte == 0) {
        int got = 0;
        if (d->hunting)
            d->hunting = 0; /* the overrun ends here */
        else if (d->len)
            got = judge_block(d, out);
        d->len = 0;
        return got;
    }
    if (d->hunting) {
        d->stats.bytes_discarded++;
        return 0;
    }
    if (d->len >= PROTO_MAX_BLOCK) {
        /* A 75th byte without a delimiter: no frame of any version is this long. */
        d->stats.overruns++;
        d->stats.bytes_discarded += (uint32_t)d->len + 1u;
        d->len = 0;
        d->hunting = 1;
        return 0;
    }
    d->buf[d->len++] = byte;
    return 0;
}
