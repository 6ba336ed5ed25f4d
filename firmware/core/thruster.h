/*
 * The thruster board's rules (docs/protocol.md, "Watchdog and arming"), time passed in [ms].
 * The C twin of usv_docking.stm32.mcu_sim.McuLogic; no hardware access.
 *
 * 1. Boot: outputs neutral, disarmed, LINK_TIMEOUT and NOT_ARMED set.
 * 2. Every valid command (one the decoder returned: intact, not a repeat) feeds the watchdog;
 *    ARM = 1 applies its setpoints clamped into [pwm_min, pwm_max] (PWM_CLAMPED when that
 *    changed them), ARM = 0 goes neutral and disarms. ARM never comes from a damaged frame
 *    because only the decoder's frames reach thruster_on_command().
 * 3. No valid command for watchdog_ms: neutral, disarmed, LINK_TIMEOUT, watchdog_trips + 1.
 * 4. Supply below undervoltage_mv (when measured, i.e. supply_mv != 0): neutral.
 * 5. ESC arming hold: for esc_arm_ms after boot the outputs stay neutral whatever arrives,
 *    so the ESCs see the steady neutral they need to arm; the board reports NOT_ARMED then.
 */
#ifndef USV_THRUSTER_H
#define USV_THRUSTER_H

#include <stdint.h>

#include "proto.h"

typedef struct {
    uint16_t pwm_neutral;     /* [us] 1500 */
    uint16_t pwm_min;         /* [us] 1100, hard limit */
    uint16_t pwm_max;         /* [us] 1900, hard limit */
    uint32_t watchdog_ms;     /* 200 */
    uint16_t undervoltage_mv; /* 10500; 0 disables */
    uint32_t esc_arm_ms;      /* neutral hold after boot; 0 disables */
} thruster_config_t;

#define THRUSTER_CONFIG_DEFAULT {1500u, 1100u, 1900u, 200u, 10500u, 2000u}

typedef struct {
    thruster_config_t cfg;
    uint32_t boot_ms;
    uint32_t last_valid_rx_ms;
    uint8_t armed;
    uint8_t link_ok;
    uint8_t clamped;
    uint8_t rx_error_since_telemetry;
    uint8_t esc_hold; /* still inside the ESC arming hold */
    uint16_t echo_seq;
    uint16_t setpoint[2];
    uint16_t applied[2];
    uint16_t watchdog_trips;
    uint16_t rx_errors;
    uint16_t tx_seq;
    uint16_t supply_mv; /* 0 = not measured */
} thruster_t;

/* Power-on reset. Returns 0, or -1 if the config is inconsistent (then it uses the defaults). */
int thruster_init(thruster_t *t, const thruster_config_t *cfg, uint32_t now_ms);
void thruster_on_command(thruster_t *t, const proto_command_t *c, uint32_t now_ms);
void thruster_on_rx_errors(thruster_t *t, uint32_t count);
void thruster_set_supply_mv(thruster_t *t, uint16_t mv);
/* Watchdog and output stage; returns the pulse widths to apply (left, right) in out[2]. */
void thruster_tick(thruster_t *t, uint32_t now_ms, uint16_t out[2]);
uint16_t thruster_faults(const thruster_t *t);
/* The next telemetry frame (advances tx_seq, clears RX_ERROR). pwm_readback: what the output
 * stage really holds (the timer's compare registers in us), reported instead of the setpoint. */
void thruster_telemetry(thruster_t *t, uint32_t now_ms, const uint16_t pwm_readback[2], proto_telemetry_t *out);
/* Thrust reaches the ESCs (no fault that forces neutral). */
int thruster_passing(const thruster_t *t);

#endif
