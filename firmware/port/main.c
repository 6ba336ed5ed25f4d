/*
 * Thruster-board main loop: bytes from the USART1 RX ring through the frame decoder into the
 * thruster logic, the logic's outputs into TIM3's compare registers, telemetry (reporting what
 * those registers hold) out through the TX ring. Woken by every interrupt (SysTick 1 kHz, RX).
 */
#include "../core/proto.h"
#include "../core/thruster.h"
#include "board.h"
#include "port.h"

static proto_decoder_t decoder;
static thruster_t logic;
static port_clocks_t clocks;

static void send_telemetry(uint32_t now)
{
    uint16_t readback[2];
    proto_telemetry_t t;
    uint8_t wire[PROTO_TELEMETRY_FRAME];
    port_pwm_readback(readback);
    thruster_telemetry(&logic, now, readback, &t);
    port_tx_frame(wire, (uint32_t)proto_encode_telemetry(&t, PROTO_VERSION, wire));
}

/* LEDs (docs/firmware.md): green solid = thrust passing, 1 Hz = link up but disarmed,
 * off = no link; red solid = no valid command for 200 ms, 50 ms flash = a frame rejected;
 * both alternating at 4 Hz = ESC arming hold after boot, red 4 Hz alone = undervoltage. */
static void leds(uint32_t now, uint16_t faults, uint32_t last_reject_ms)
{
    int green, red;
    if (logic.esc_hold) {
        green = (now / 125u) & 1u;
        red = !green;
    } else {
        green = thruster_passing(&logic) ? 1 : logic.link_ok ? (int)((now / 500u) & 1u) : 0;
        red = (faults & PROTO_FAULT_LINK_TIMEOUT) || (uint32_t)(now - last_reject_ms) < 50u;
        if (faults & PROTO_FAULT_UNDERVOLTAGE)
            red = (now / 125u) & 1u;
    }
    port_leds(green, red);
}

int main(void)
{
    const thruster_config_t cfg = THRUSTER_CONFIG_DEFAULT;
    port_init(&clocks, cfg.pwm_neutral);
    uint32_t now = port_now_ms();
    thruster_init(&logic, &cfg, now);
    proto_decoder_init(&decoder, BOARD_INTERBYTE_TIMEOUT_MS, PROTO_ACCEPT_COMMAND);
    uint32_t rx_errors_seen = 0, last_tx = now - BOARD_TELEMETRY_PERIOD_MS, last_reject = now - 1000u;
    uint16_t out[2];
    for (;;) {
        uint8_t b;
        proto_frame_t f;
        now = port_now_ms();
        while (port_rx_pop(&b)) {
            if (proto_decoder_feed(&decoder, b, now, &f)) {
                thruster_on_command(&logic, &f.u.command, now);
                thruster_tick(&logic, now, out);
                port_pwm_set(out[0], out[1]);
                send_telemetry(now); /* one reply per valid command */
                last_tx = now;
            }
        }
        proto_decoder_poll(&decoder, now);
        uint32_t errors = proto_stats_rx_errors(&decoder.stats);
        if (errors != rx_errors_seen) {
            thruster_on_rx_errors(&logic, errors - rx_errors_seen);
            rx_errors_seen = errors;
            last_reject = now;
        }
        thruster_set_supply_mv(&logic, port_supply_mv());
        thruster_tick(&logic, now, out);
        port_pwm_set(out[0], out[1]);
        if ((uint32_t)(now - last_tx) >= BOARD_TELEMETRY_PERIOD_MS) {
            send_telemetry(now);
            last_tx = now;
        }
        port_tx_pump();
        leds(now, thruster_faults(&logic), last_reject);
        port_watchdog_refresh();
        port_idle();
    }
}
