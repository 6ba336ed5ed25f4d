/*
 * Host shim over the portable core for the pytest suite (ctypes on libfwcore.so):
 * flat, fixed-width entry points so the Python side needs no struct layouts.
 * Not part of the firmware image.
 */
#include <stdlib.h>
#include <string.h>

#include "../core/proto.h"
#include "../core/thruster.h"

uint32_t fwh_crc32(const uint8_t *p, uint32_t n) { return proto_crc32(p, n); }
uint32_t fwh_cobs_encode(const uint8_t *src, uint32_t n, uint8_t *dst) { return (uint32_t)proto_cobs_encode(src, n, dst); }
int32_t fwh_cobs_decode(const uint8_t *src, uint32_t n, uint8_t *dst) { return proto_cobs_decode(src, n, dst); }

uint32_t fwh_encode_command(uint32_t seq, uint32_t left, uint32_t right, uint32_t flags, uint32_t version, uint8_t *out)
{
    proto_command_t c = {(uint16_t)seq, (uint16_t)left, (uint16_t)right, (uint8_t)flags};
    return (uint32_t)proto_encode_command(&c, (uint8_t)version, out);
}

/* f: seq, echo_seq, pwm_left, pwm_right, faults, watchdog_trips, rx_errors, uptime_ms, supply_mv */
uint32_t fwh_encode_telemetry(const uint32_t f[9], uint32_t version, uint8_t *out)
{
    proto_telemetry_t t = {(uint16_t)f[0], (uint16_t)f[1], (uint16_t)f[2], (uint16_t)f[3], (uint16_t)f[4],
                           (uint16_t)f[5], (uint16_t)f[6], f[7], (uint16_t)f[8]};
    return (uint32_t)proto_encode_telemetry(&t, (uint8_t)version, out);
}

void *fwh_decoder_new(uint32_t interbyte_timeout_ms, uint32_t accept)
{
    proto_decoder_t *d = malloc(sizeof *d);
    if (d)
        proto_decoder_init(d, interbyte_timeout_ms, (uint8_t)accept);
    return d;
}

void fwh_decoder_free(void *d) { free(d); }
void fwh_decoder_reset(void *d) { proto_decoder_reset(d); }
void fwh_decoder_poll(void *d, uint32_t now_ms) { proto_decoder_poll(d, now_ms); }
uint32_t fwh_decoder_pending(void *d) { return ((proto_decoder_t *)d)->len; }

/* Feed n bytes; each accepted frame writes 10 words to out (msg_type then 9 fields: a command's
 * are seq, pwm_left, pwm_right, flags, 0...; a telemetry's as fwh_encode_telemetry). Returns
 * the number of frames (at most max_frames are written, the rest are counted but dropped). */
uint32_t fwh_decoder_feed(void *dv, const uint8_t *data, uint32_t n, uint32_t now_ms, uint32_t *out, uint32_t max_frames)
{
    proto_decoder_t *d = dv;
    uint32_t got = 0;
    for (uint32_t i = 0; i < n; i++) {
        proto_frame_t f;
        if (!proto_decoder_feed(d, data[i], now_ms, &f))
            continue;
        if (got < max_frames) {
            uint32_t *w = out + 10u * got;
            memset(w, 0, 10 * sizeof *w);
            w[0] = f.msg_type;
            if (f.msg_type == PROTO_MSG_COMMAND) {
                w[1] = f.u.command.seq;
                w[2] = f.u.command.pwm_left;
                w[3] = f.u.command.pwm_right;
                w[4] = f.u.command.flags;
            } else {
                const proto_telemetry_t *t = &f.u.telemetry;
                w[1] = t->seq;
                w[2] = t->echo_seq;
                w[3] = t->pwm_left;
                w[4] = t->pwm_right;
                w[5] = t->faults;
                w[6] = t->watchdog_trips;
                w[7] = t->rx_errors;
                w[8] = t->uptime_ms;
                w[9] = t->supply_mv;
            }
        }
        got++;
    }
    return got;
}

/* The 14 counters in proto_stats_t order. */
void fwh_decoder_stats(void *d, uint32_t out[14]) { memcpy(out, &((proto_decoder_t *)d)->stats, 14 * sizeof(uint32_t)); }
uint32_t fwh_stats_rx_errors(void *d) { return proto_stats_rx_errors(&((proto_decoder_t *)d)->stats); }

/* cfg: pwm_neutral, pwm_min, pwm_max, watchdog_ms, undervoltage_mv, esc_arm_ms; NULL = defaults. */
void *fwh_thruster_new(const uint32_t *cfg, uint32_t now_ms, int32_t *rc)
{
    thruster_t *t = malloc(sizeof *t);
    if (!t)
        return NULL;
    thruster_config_t c = THRUSTER_CONFIG_DEFAULT;
    if (cfg) {
        c.pwm_neutral = (uint16_t)cfg[0];
        c.pwm_min = (uint16_t)cfg[1];
        c.pwm_max = (uint16_t)cfg[2];
        c.watchdog_ms = cfg[3];
        c.undervoltage_mv = (uint16_t)cfg[4];
        c.esc_arm_ms = cfg[5];
    }
    int r = thruster_init(t, &c, now_ms);
    if (rc)
        *rc = r;
    return t;
}

void fwh_thruster_free(void *t) { free(t); }

void fwh_thruster_command(void *t, uint32_t seq, uint32_t left, uint32_t right, uint32_t flags, uint32_t now_ms)
{
    proto_command_t c = {(uint16_t)seq, (uint16_t)left, (uint16_t)right, (uint8_t)flags};
    thruster_on_command(t, &c, now_ms);
}

void fwh_thruster_rx_errors(void *t, uint32_t count) { thruster_on_rx_errors(t, count); }
void fwh_thruster_supply(void *t, uint32_t mv) { thruster_set_supply_mv(t, (uint16_t)mv); }
uint32_t fwh_thruster_faults(void *t) { return thruster_faults(t); }

/* Returns left | right << 16. */
uint32_t fwh_thruster_tick(void *t, uint32_t now_ms)
{
    uint16_t out[2];
    thruster_tick(t, now_ms, out);
    return out[0] | ((uint32_t)out[1] << 16);
}

/* Telemetry as the firmware sends it, the applied PWM as the read-back; 9 fields as above. */
void fwh_thruster_telemetry(void *tv, uint32_t now_ms, uint32_t out[9])
{
    thruster_t *t = tv;
    proto_telemetry_t f;
    thruster_telemetry(t, now_ms, t->applied, &f);
    uint32_t w[9] = {f.seq, f.echo_seq, f.pwm_left, f.pwm_right, f.faults, f.watchdog_trips, f.rx_errors, f.uptime_ms, f.supply_mv};
    memcpy(out, w, sizeof w);
}
