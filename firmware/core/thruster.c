/* The thruster board's rules; see thruster.h and docs/protocol.md. */
#include "thruster.h"

static const thruster_config_t default_config = THRUSTER_CONFIG_DEFAULT;

int thruster_init(thruster_t *t, const thruster_config_t *cfg, uint32_t now_ms)
{
    int rc = 0;
    uint8_t *p = (uint8_t *)t;
    for (unsigned i = 0; i < sizeof *t; i++)
        p[i] = 0;
    if (cfg == 0 || !(cfg->pwm_min <= cfg->pwm_neutral && cfg->pwm_neutral <= cfg->pwm_max) || cfg->watchdog_ms == 0) {
        rc = cfg == 0 ? 0 : -1;
        cfg = &default_config;
    }
    t->cfg = *cfg;
    t->boot_ms = now_ms;
    t->esc_hold = t->cfg.esc_arm_ms > 0;
    t->setpoint[0] = t->setpoint[1] = t->cfg.pwm_neutral;
    t->applied[0] = t->applied[1] = t->cfg.pwm_neutral;
    return rc;
}

static uint16_t clamp(const thruster_t *t, uint16_t v)
{
    return v < t->cfg.pwm_min ? t->cfg.pwm_min : v > t->cfg.pwm_max ? t->cfg.pwm_max : v;
}

static int undervolt(const thruster_t *t)
{
    return t->cfg.undervoltage_mv > 0 && t->supply_mv != 0 && t->supply_mv < t->cfg.undervoltage_mv;
}

void thruster_on_command(thruster_t *t, const proto_command_t *c, uint32_t now_ms)
{
    uint16_t ignored[2];
    t->last_valid_rx_ms = now_ms;
    t->link_ok = 1;
    t->echo_seq = c->seq;
    if (c->flags & PROTO_FLAG_ARM) {
        uint16_t l = clamp(t, c->pwm_left), r = clamp(t, c->pwm_right);
        t->clamped = l != c->pwm_left || r != c->pwm_right;
        t->setpoint[0] = l;
        t->setpoint[1] = r;
        t->armed = 1;
    } else {
        t->clamped = 0;
        t->armed = 0;
    }
    thruster_tick(t, now_ms, ignored);
}

void thruster_on_rx_errors(thruster_t *t, uint32_t count)
{
    if (count > 0) {
        t->rx_errors = (uint16_t)(t->rx_errors + count);
        t->rx_error_since_telemetry = 1;
    }
}

void thruster_set_supply_mv(thruster_t *t, uint16_t mv)
{
    t->supply_mv = mv;
}

void thruster_tick(thruster_t *t, uint32_t now_ms, uint16_t out[2])
{
    if (t->link_ok && (uint32_t)(now_ms - t->last_valid_rx_ms) >= t->cfg.watchdog_ms) {
        t->link_ok = 0;
        t->armed = 0;
        t->watchdog_trips++;
    }
    if (t->esc_hold && (uint32_t)(now_ms - t->boot_ms) >= t->cfg.esc_arm_ms)
        t->esc_hold = 0;
    if (thruster_passing(t)) {
        t->applied[0] = t->setpoint[0];
        t->applied[1] = t->setpoint[1];
    } else {
        t->applied[0] = t->applied[1] = t->cfg.pwm_neutral;
    }
    out[0] = t->applied[0];
    out[1] = t->applied[1];
}

int thruster_passing(const thruster_t *t)
{
    return t->armed && t->link_ok && !t->esc_hold && !undervolt(t);
}

uint16_t thruster_faults(const thruster_t *t)
{
    uint16_t f = 0;
    if (!t->link_ok)
        f |= PROTO_FAULT_LINK_TIMEOUT;
    if (!t->armed || t->esc_hold)
        f |= PROTO_FAULT_NOT_ARMED;
    if (undervolt(t))
        f |= PROTO_FAULT_UNDERVOLTAGE;
    if (t->clamped && t->armed && !t->esc_hold)
        f |= PROTO_FAULT_PWM_CLAMPED;
    if (t->rx_error_since_telemetry)
        f |= PROTO_FAULT_RX_ERROR;
    return f;
}

void thruster_telemetry(thruster_t *t, uint32_t now_ms, const uint16_t pwm_readback[2], proto_telemetry_t *out)
{
    out->seq = t->tx_seq;
    out->echo_seq = t->echo_seq;
    out->pwm_left = pwm_readback[0];
    out->pwm_right = pwm_readback[1];
    out->faults = thruster_faults(t);
    out->watchdog_trips = t->watchdog_trips;
    out->rx_errors = t->rx_errors;
    out->uptime_ms = (uint32_t)(now_ms - t->boot_ms);
    out->supply_mv = t->supply_mv;
    t->tx_seq++;
    t->rx_error_since_telemetry = 0;
}
