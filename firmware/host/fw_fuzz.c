/*
 * Seeded fuzz of the firmware's frame decoder (host build): a continuous stream of random
 * valid frames in which every other frame takes one event, then random bytes.
 *
 * Events: a lost byte, an inserted random byte, a flipped bit, a truncation (the frame torn
 * off, sometimes followed by a silence past the inter-byte timeout), length abuse (a correct
 * CRC over a lying length byte, a known type with the wrong payload size, an over-long block,
 * an unknown type, another version), a burst of random bytes, the frame sent twice.
 *
 * Rules checked (exit 1 if any fails):
 *   accepted_corrupt = 0      every accepted frame is one that was sent intact, field for field
 *   clean_frames_lost = 0     every frame no event touched arrives
 *   duplicates_delivered = 0  a frame sent twice arrives once
 *   random_accepted = 0       random bytes give no frame
 * Prints one JSON object. Usage: fw_fuzz [--seed N] [--stream-bytes N] [--random-bytes N]
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/proto.h"

static uint64_t rng_state;

static uint32_t rnd(void)
{
    /* xorshift64* */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    return (uint32_t)((rng_state * 2685821657736338717ull) >> 32);
}

static uint32_t rnd_below(uint32_t n) { return (uint32_t)(((uint64_t)rnd() * n) >> 32); }

#define RING 64u

typedef struct {
    proto_frame_t f;
    int clean;
    int accepted;
} sent_t;

static sent_t ring[RING];
static uint64_t n_sent;
static proto_decoder_t dec;
static uint32_t now_ms;

static struct {
    uint64_t stream_bytes, random_bytes, frames_sent, events, accepted, accepted_corrupt, false_arms,
        clean_frames_lost, duplicates_sent, duplicates_delivered, random_accepted;
    uint64_t lost, inserted, flipped, truncated, timeouts_forced, length_abuse, bursts;
} st;

static int same(const proto_frame_t *a, const proto_frame_t *b)
{
    if (a->msg_type != b->msg_type)
        return 0;
    if (a->msg_type == PROTO_MSG_COMMAND) {
        const proto_command_t *x = &a->u.command, *y = &b->u.command;
        return x->seq == y->seq && x->pwm_left == y->pwm_left && x->pwm_right == y->pwm_right && x->flags == y->flags;
    }
    const proto_telemetry_t *x = &a->u.telemetry, *y = &b->u.telemetry;
    return x->seq == y->seq && x->echo_seq == y->echo_seq && x->pwm_left == y->pwm_left &&
           x->pwm_right == y->pwm_right && x->faults == y->faults && x->watchdog_trips == y->watchdog_trips &&
           x->rx_errors == y->rx_errors && x->uptime_ms == y->uptime_ms && x->supply_mv == y->supply_mv;
}

static void on_accept(const proto_frame_t *f, int random_phase)
{
    st.accepted++;
    if (random_phase) {
        st.random_accepted++;
        return;
    }
    for (uint64_t k = 0; k < 8 && k < n_sent; k++) {
        sent_t *s = &ring[(n_sent - 1 - k) % RING];
        if (same(&s->f, f)) {
            if (++s->accepted > 1)
                st.duplicates_delivered++;
            return;
        }
    }
    st.accepted_corrupt++;
    if (f->msg_type == PROTO_MSG_COMMAND && (f->u.command.flags & PROTO_FLAG_ARM))
        st.false_arms++;
}

static void feed(const uint8_t *p, size_t n, int random_phase)
{
    for (size_t i = 0; i < n; i++) {
        proto_frame_t f;
        if (proto_decoder_feed(&dec, p[i], now_ms, &f))
            on_accept(&f, random_phase);
    }
    if (random_phase)
        st.random_bytes += n;
    else
        st.stream_bytes += n;
}

static uint16_t seq_next[2];

static size_t random_frame(proto_frame_t *f, uint8_t *wire)
{
    if (rnd() & 1u) {
        f->msg_type = PROTO_MSG_COMMAND;
        proto_command_t *c = &f->u.command;
        c->seq = seq_next[0]++;
        c->pwm_left = (uint16_t)rnd();
        c->pwm_right = (uint16_t)rnd();
        c->flags = (uint8_t)(rnd() & 1u);
        return proto_encode_command(c, PROTO_VERSION, wire);
    }
    f->msg_type = PROTO_MSG_TELEMETRY;
    proto_telemetry_t *t = &f->u.telemetry;
    t->seq = seq_next[1]++;
    t->echo_seq = (uint16_t)rnd();
    t->pwm_left = (uint16_t)rnd();
    t->pwm_right = (uint16_t)rnd();
    t->faults = (uint16_t)rnd();
    t->watchdog_trips = (uint16_t)rnd();
    t->rx_errors = (uint16_t)rnd();
    t->uptime_ms = rnd();
    t->supply_mv = (uint16_t)rnd();
    return proto_encode_telemetry(t, PROTO_VERSION, wire);
}

/* A frame with a correct CRC over a lie: wrong length byte, wrong size for its type, unknown type
 * or another version. None of these may be accepted; they are not recorded as sent. */
static size_t abusive_frame(uint8_t *wire)
{
    uint8_t pkt[PROTO_MAX_PACKET + 8];
    uint32_t kind = rnd_below(5);
    uint32_t n_payload;
    uint8_t type = rnd() & 1u ? PROTO_MSG_COMMAND : PROTO_MSG_TELEMETRY;
    uint8_t version = PROTO_VERSION, len_byte;
    switch (kind) {
    case 0: /* a lying length byte */
        n_payload = type == PROTO_MSG_COMMAND ? PROTO_COMMAND_PAYLOAD : PROTO_TELEMETRY_PAYLOAD;
        do
            len_byte = (uint8_t)rnd();
        while (len_byte == n_payload);
        break;
    case 1: /* consistent length byte, wrong size for the type (up to the 64-byte maximum and past it) */
        do
            n_payload = rnd_below(PROTO_MAX_PAYLOAD + 4);
        while (n_payload == (type == PROTO_MSG_COMMAND ? PROTO_COMMAND_PAYLOAD : PROTO_TELEMETRY_PAYLOAD));
        len_byte = (uint8_t)n_payload;
        break;
    case 2: /* a known type under another version */
        n_payload = type == PROTO_MSG_COMMAND ? PROTO_COMMAND_PAYLOAD : PROTO_TELEMETRY_PAYLOAD;
        len_byte = (uint8_t)n_payload;
        do
            version = (uint8_t)rnd();
        while (version == PROTO_VERSION);
        break;
    default: /* an unknown type: skipped, never returned */
        do
            type = (uint8_t)rnd();
        while (type == PROTO_MSG_COMMAND || type == PROTO_MSG_TELEMETRY);
        n_payload = rnd_below(PROTO_MAX_PAYLOAD + 1);
        len_byte = (uint8_t)n_payload;
        break;
    }
    pkt[0] = version;
    pkt[1] = type;
    pkt[2] = (uint8_t)rnd();
    pkt[3] = (uint8_t)rnd();
    pkt[4] = len_byte;
    for (uint32_t i = 0; i < n_payload; i++)
        pkt[5 + i] = (uint8_t)rnd();
    size_t body = 5 + n_payload;
    uint32_t crc = proto_crc32(pkt, body);
    for (int i = 0; i < 4; i++)
        pkt[body + i] = (uint8_t)(crc >> (8 * i));
    wire[0] = 0;
    size_t m = proto_cobs_encode(pkt, body + 4, wire + 1);
    wire[m + 1] = 0;
    return m + 2;
}

static void record(const proto_frame_t *f, int clean)
{
    sent_t *s = &ring[n_sent % RING];
    /* The frame two places back must have arrived by now if it was clean. */
    if (n_sent >= 3) {
        sent_t *old = &ring[(n_sent - 3) % RING];
        if (old->clean && old->accepted != 1)
            st.clean_frames_lost++;
    }
    s->f = *f;
    s->clean = clean;
    s->accepted = 0;
    n_sent++;
    st.frames_sent++;
}

static void one_event(void)
{
    uint8_t wire[512];
    proto_frame_t f;
    size_t n = random_frame(&f, wire);
    uint32_t ev = rnd_below(8);
    uint8_t junk[320];
    size_t k;
    record(&f, 0);
    st.events++;
    switch (ev) {
    case 0: /* a lost byte anywhere, delimiters included */
        k = rnd_below((uint32_t)n);
        memmove(wire + k, wire + k + 1, n - k - 1);
        feed(wire, n - 1, 0);
        st.lost++;
        break;
    case 1: /* an inserted random byte */
        k = rnd_below((uint32_t)n + 1);
        memmove(wire + k + 1, wire + k, n - k);
        wire[k] = (uint8_t)rnd();
        feed(wire, n + 1, 0);
        st.inserted++;
        break;
    case 2: /* one flipped bit */
        k = rnd_below((uint32_t)n);
        wire[k] ^= (uint8_t)(1u << rnd_below(8));
        feed(wire, n, 0);
        st.flipped++;
        break;
    case 3: /* torn off: the tail, closing delimiter included, never comes */
        k = 1 + rnd_below((uint32_t)n - 2);
        feed(wire, k, 0);
        if (rnd() & 1u) {
            now_ms += 60; /* silence past the inter-byte timeout */
            st.timeouts_forced++;
        }
        st.truncated++;
        break;
    case 4: /* length abuse with a correct CRC, then the real frame clean */
        n = abusive_frame(junk);
        feed(junk, n, 0);
        st.length_abuse++;
        ring[(n_sent - 1) % RING].clean = 1;
        n = proto_encode_command(&f.u.command, PROTO_VERSION, wire);
        if (f.msg_type == PROTO_MSG_TELEMETRY)
            n = proto_encode_telemetry(&f.u.telemetry, PROTO_VERSION, wire);
        feed(wire, n, 0);
        break;
    case 5: /* an over-long block (no delimiter for 75..320 bytes), then the frame */
        k = PROTO_MAX_BLOCK + 1 + rnd_below(sizeof junk - PROTO_MAX_BLOCK - 1);
        junk[0] = 0;
        for (size_t i = 1; i < k; i++)
            junk[i] = (uint8_t)(1 + rnd_below(255));
        feed(junk, k, 0);
        st.length_abuse++;
        ring[(n_sent - 1) % RING].clean = 1;
        feed(wire, n, 0);
        break;
    case 6: /* a burst of random bytes (one in 16 a zero), then the frame */
        k = 1 + rnd_below(100);
        for (size_t i = 0; i < k; i++) {
            uint8_t b = (uint8_t)rnd();
            junk[i] = b < 16 ? 0 : b;
        }
        feed(junk, k, 0);
        st.bursts++;
        ring[(n_sent - 1) % RING].clean = 1;
        feed(wire, n, 0);
        break;
    default: /* the whole frame twice */
        feed(wire, n, 0);
        feed(wire, n, 0);
        st.duplicates_sent++;
        break;
    }
}

int main(int argc, char **argv)
{
    uint64_t seed = 1, stream_target = 1000000, random_target = 1000000;
    for (int i = 1; i + 1 < argc; i += 2) {
        if (!strcmp(argv[i], "--seed"))
            seed = strtoull(argv[i + 1], NULL, 0);
        else if (!strcmp(argv[i], "--stream-bytes"))
            stream_target = strtoull(argv[i + 1], NULL, 0);
        else if (!strcmp(argv[i], "--random-bytes"))
            random_target = strtoull(argv[i + 1], NULL, 0);
        else {
            fprintf(stderr, "usage: %s [--seed N] [--stream-bytes N] [--random-bytes N]\n", argv[0]);
            return 2;
        }
    }
    rng_state = seed * 0x9E3779B97F4A7C15ull + 1;
    proto_decoder_init(&dec, 50, PROTO_ACCEPT_COMMAND | PROTO_ACCEPT_TELEMETRY);
    seq_next[0] = (uint16_t)rnd();
    seq_next[1] = (uint16_t)rnd();
    while (st.stream_bytes < stream_target) {
        uint8_t wire[PROTO_TELEMETRY_FRAME];
        proto_frame_t f;
        size_t n = random_frame(&f, wire);
        record(&f, 1);
        feed(wire, n, 0);
        one_event();
        now_ms++;
    }
    /* Two clean frames flush the last checks. */
    for (int i = 0; i < 3; i++) {
        uint8_t wire[PROTO_TELEMETRY_FRAME];
        proto_frame_t f;
        size_t n = random_frame(&f, wire);
        record(&f, 1);
        feed(wire, n, 0);
    }
    /* Random bytes: half uniform, half rich in zeros (many short blocks reach the CRC). */
    proto_decoder_reset(&dec);
    while (st.random_bytes < random_target) {
        uint8_t buf[4096];
        int zero_rich = (st.random_bytes / sizeof buf) & 1u;
        for (size_t i = 0; i < sizeof buf; i++) {
            uint8_t b = (uint8_t)rnd();
            buf[i] = zero_rich && b < 16 ? 0 : b;
        }
        feed(buf, sizeof buf, 1);
    }
    const proto_stats_t *s = &dec.stats;
    int ok = st.accepted_corrupt == 0 && st.clean_frames_lost == 0 && st.duplicates_delivered == 0 &&
             st.random_accepted == 0;
    printf("{\"seed\": %llu, \"fuzz_bytes\": %llu, \"stream_bytes\": %llu, \"random_bytes\": %llu, "
           "\"frames_sent\": %llu, \"events\": %llu, \"lost_bytes\": %llu, \"inserted_bytes\": %llu, "
           "\"bit_flips\": %llu, \"truncations\": %llu, \"forced_timeouts\": %llu, \"length_abuse\": %llu, "
           "\"random_bursts\": %llu, \"duplicates_sent\": %llu, \"accepted\": %llu, \"accepted_corrupt\": %llu, "
           "\"false_arms\": %llu, \"clean_frames_lost\": %llu, \"duplicates_delivered\": %llu, "
           "\"random_accepted\": %llu, \"decoder\": {\"framing_errors\": %u, \"length_errors\": %u, "
           "\"crc_errors\": %u, \"version_errors\": %u, \"overruns\": %u, \"unknown_types\": %u, "
           "\"duplicates\": %u, \"gaps\": %u, \"timeouts\": %u}, \"ok\": %s}\n",
           (unsigned long long)seed, (unsigned long long)(st.stream_bytes + st.random_bytes),
           (unsigned long long)st.stream_bytes, (unsigned long long)st.random_bytes,
           (unsigned long long)st.frames_sent, (unsigned long long)st.events, (unsigned long long)st.lost,
           (unsigned long long)st.inserted, (unsigned long long)st.flipped, (unsigned long long)st.truncated,
           (unsigned long long)st.timeouts_forced, (unsigned long long)st.length_abuse,
           (unsigned long long)st.bursts, (unsigned long long)st.duplicates_sent, (unsigned long long)st.accepted,
           (unsigned long long)st.accepted_corrupt, (unsigned long long)st.false_arms,
           (unsigned long long)st.clean_frames_lost, (unsigned long long)st.duplicates_delivered,
           (unsigned long long)st.random_accepted, (unsigned)s->framing_errors, (unsigned)s->length_errors,
           (unsigned)s->crc_errors, (unsigned)s->version_errors, (unsigned)s->overruns, (unsigned)s->unknown_types,
           (unsigned)s->duplicates, (unsigned)s->gaps, (unsigned)s->timeouts, ok ? "true" : "false");
    return ok ? 0 : 1;
}
