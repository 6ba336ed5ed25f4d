/*
 * Pin and timer map of the thruster board (STM32F103RC) and what QEMU's model lacks.
 * docs/firmware.md has the wiring.
 *
 *   USART1  PA9 TX -> host RX, PA10 RX <- host TX (pull-up), 115200 8N1
 *   TIM3    CH1 PA6 left ESC, CH2 PA7 right ESC: 1 MHz tick, so CCR = pulse width [us]
 *   LEDs    PB12 green (link/arming), PB13 red (faults), active high
 *   IWDG    ~250 ms (LSI 40 kHz / 32, reload 312), refreshed by the main loop
 *   SysTick 1 kHz, the firmware's clock (100 Hz + interpolation under QEMU, see below)
 *
 * BOARD_QEMU_F100 builds for QEMU's stm32vldiscovery (an STM32F100RB: 128 KB flash, 8 KB RAM,
 * SYSCLK fixed at 24 MHz). QEMU 7.2 models its USARTs and the Cortex-M3 core (NVIC, SysTick)
 * only; RCC, GPIO, TIM1-17, IWDG, ADC and DMA are "unimplemented devices": writes are ignored
 * and reads return 0 (hw/arm/stm32f100_soc.c). So under QEMU the port layer
 *   - skips the clock tree set-up (its ready flags would never come up),
 *   - still writes TIM3 but keeps a RAM copy of the compare registers to read back, because
 *     the model's CCR1/CCR2 read 0: the PWM waveform itself is not emulated,
 *   - writes GPIO and IWDG to no effect: the LEDs and the hardware watchdog reset are not
 *     emulated.
 */
#ifndef USV_BOARD_H
#define USV_BOARD_H

#if defined(BOARD_QEMU_F100)
#define BOARD_NAME "qemu-stm32vldiscovery"
#define BOARD_HAS_CLOCK_TREE 0
#define BOARD_TIMER_READBACK 0
#define BOARD_SYSCLK_HZ 24000000u
/* QEMU re-arms a late SysTick from "now", so every late tick loses time: on a loaded host a
 * 1 kHz tick ran 10-50 % slow. Ten times fewer ticks lose ten times less; port_now_ms()
 * interpolates the milliseconds in between from the SysTick counter. */
#define BOARD_TICK_MS 10u
#elif defined(BOARD_F103RC)
#define BOARD_NAME "stm32f103rc"
#define BOARD_HAS_CLOCK_TREE 1
#define BOARD_TIMER_READBACK 1
#define BOARD_SYSCLK_HZ 72000000u /* HSE 8 MHz x 9; 8 MHz on HSI if the crystal fails */
#define BOARD_TICK_MS 1u
#else
#error "define BOARD_F103RC or BOARD_QEMU_F100"
#endif

#define BOARD_BAUD 115200u
#ifndef BOARD_PWM_HZ
#define BOARD_PWM_HZ 50u /* ESC frame rate: 50..400 Hz */
#endif
#if BOARD_PWM_HZ < 50 || BOARD_PWM_HZ > 400
#error "BOARD_PWM_HZ must be 50..400"
#endif
#define BOARD_TELEMETRY_PERIOD_MS 20u
#define BOARD_INTERBYTE_TIMEOUT_MS 50u

#endif
