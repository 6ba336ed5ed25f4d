/*
 * The few STM32F1 registers the firmware touches (RM0008), register level, no vendor HAL.
 * Addresses are the same on the F103 (the board) and the F100 (QEMU's stm32vldiscovery).
 */
#ifndef USV_STM32F1_H
#define USV_STM32F1_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(addr))

/* RCC */
#define RCC_BASE 0x40021000u
#define RCC_CR REG(RCC_BASE + 0x00u)
#define RCC_CFGR REG(RCC_BASE + 0x04u)
#define RCC_APB2ENR REG(RCC_BASE + 0x18u)
#define RCC_APB1ENR REG(RCC_BASE + 0x1Cu)
#define RCC_CSR REG(RCC_BASE + 0x24u)
#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_PLL 0x2u
#define RCC_CFGR_SWS_MASK (0x3u << 2)
#define RCC_CFGR_SWS_PLL (0x2u << 2)
#define RCC_CFGR_PPRE1_DIV2 (0x4u << 8)
#define RCC_CFGR_PLLSRC_HSE (1u << 16)
#define RCC_CFGR_PLLMUL9 (0x7u << 18)
#define RCC_APB2ENR_AFIOEN (1u << 0)
#define RCC_APB2ENR_IOPAEN (1u << 2)
#define RCC_APB2ENR_IOPBEN (1u << 3)
#define RCC_APB2ENR_USART1EN (1u << 14)
#define RCC_APB1ENR_TIM3EN (1u << 1)
#define RCC_CSR_RMVF (1u << 24)
#define RCC_CSR_IWDGRSTF (1u << 29)

/* Flash interface */
#define FLASH_ACR REG(0x40022000u)
#define FLASH_ACR_LATENCY_2 0x2u
#define FLASH_ACR_PRFTBE (1u << 4)

/* GPIO (F1 style: CRL/CRH nibbles per pin) */
#define GPIOA_BASE 0x40010800u
#define GPIOB_BASE 0x40010C00u
#define GPIO_CRL(b) REG((b) + 0x00u)
#define GPIO_CRH(b) REG((b) + 0x04u)
#define GPIO_ODR(b) REG((b) + 0x0Cu)
#define GPIO_BSRR(b) REG((b) + 0x10u)
#define GPIO_MODE_AF_PP_50MHZ 0xBu  /* CNF 10, MODE 11 */
#define GPIO_MODE_OUT_PP_2MHZ 0x2u  /* CNF 00, MODE 10 */
#define GPIO_MODE_IN_PULL 0x8u      /* CNF 10, MODE 00; ODR picks up/down */

/* USART1 */
#define USART1_BASE 0x40013800u
#define USART1_SR REG(USART1_BASE + 0x00u)
#define USART1_DR REG(USART1_BASE + 0x04u)
#define USART1_BRR REG(USART1_BASE + 0x08u)
#define USART1_CR1 REG(USART1_BASE + 0x0Cu)
#define USART_SR_ORE (1u << 3)
#define USART_SR_RXNE (1u << 5)
#define USART_SR_TXE (1u << 7)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_CR1_UE (1u << 13)
#define USART1_IRQN 37u

/* TIM3 (general purpose, APB1) */
#define TIM3_BASE 0x40000400u
#define TIM3_CR1 REG(TIM3_BASE + 0x00u)
#define TIM3_EGR REG(TIM3_BASE + 0x14u)
#define TIM3_CCMR1 REG(TIM3_BASE + 0x18u)
#define TIM3_CCER REG(TIM3_BASE + 0x20u)
#define TIM3_PSC REG(TIM3_BASE + 0x28u)
#define TIM3_ARR REG(TIM3_BASE + 0x2Cu)
#define TIM3_CCR1 REG(TIM3_BASE + 0x34u)
#define TIM3_CCR2 REG(TIM3_BASE + 0x38u)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_EGR_UG (1u << 0)
#define TIM_CCMR1_OC1PE (1u << 3)
#define TIM_CCMR1_OC1M_PWM1 (0x6u << 4)
#define TIM_CCMR1_OC2PE (1u << 11)
#define TIM_CCMR1_OC2M_PWM1 (0x6u << 12)
#define TIM_CCER_CC1E (1u << 0)
#define TIM_CCER_CC2E (1u << 4)

/* Independent watchdog (LSI, ~40 kHz, 30..60 kHz over parts and temperature) */
#define IWDG_KR REG(0x40003000u)
#define IWDG_PR REG(0x40003004u)
#define IWDG_RLR REG(0x40003008u)
#define IWDG_SR REG(0x4000300Cu)
#define IWDG_KEY_UNLOCK 0x5555u
#define IWDG_KEY_RELOAD 0xAAAAu
#define IWDG_KEY_START 0xCCCCu

/* Cortex-M3 core */
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE_CPU (1u << 2)
#define NVIC_ISER(n) REG(0xE000E100u + 4u * (n))
#define NVIC_IPR_BYTE(irq) (*(volatile uint8_t *)(0xE000E400u + (irq)))

static inline void irq_disable(void) { __asm__ volatile("cpsid i" ::: "memory"); }
static inline void irq_enable(void) { __asm__ volatile("cpsie i" ::: "memory"); }
static inline void wait_for_interrupt(void) { __asm__ volatile("wfi"); }

#endif
