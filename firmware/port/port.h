/* The thin hardware layer under main.c: clocks, USART1 rings, TIM3 PWM, SysTick, IWDG, LEDs. */
#ifndef USV_PORT_H
#define USV_PORT_H

#include <stdint.h>

typedef struct {
    uint32_t sysclk_hz;
    uint32_t usart_clk_hz; /* APB2 */
    uint32_t tim_clk_hz;   /* APB1 timer clock */
    uint8_t hse_failed;    /* the crystal did not start: running on HSI 8 MHz */
    uint8_t iwdg_reset;    /* the last reset came from the IWDG */
} port_clocks_t;

extern volatile uint32_t port_ms;         /* SysTick count [ms], in steps of BOARD_TICK_MS */
extern volatile uint32_t port_rx_dropped; /* bytes lost: RX ring full */
extern volatile uint32_t port_uart_overruns; /* bytes lost in the USART (ORE) */
extern uint32_t port_tx_dropped;          /* telemetry frames dropped: TX ring full */

void port_init(port_clocks_t *clk, uint16_t pwm_neutral_us);
/* Milliseconds since boot, to the ms (the SysTick count plus the counter's progress). */
uint32_t port_now_ms(void);
/* Next received byte: 1 and *b, or 0 when the RX ring is empty. */
int port_rx_pop(uint8_t *b);
/* Queue a whole frame for sending, or drop it whole (returns 0) if the TX ring lacks room. */
int port_tx_frame(const uint8_t *p, uint32_t n);
/* Hand queued bytes to the USART while it can take them (the TXE interrupt sends the rest). */
void port_tx_pump(void);
/* Set the ESC pulse widths [us] and read back what the compare registers hold [us]. */
void port_pwm_set(uint16_t left_us, uint16_t right_us);
void port_pwm_readback(uint16_t out[2]);
void port_leds(int green, int red);
void port_watchdog_refresh(void);
/* Sleep until the next interrupt unless a received byte is already waiting. */
void port_idle(void);
/* Supply voltage [mV]; 0 = not measured (no ADC channel wired yet). */
uint16_t port_supply_mv(void);

#endif
