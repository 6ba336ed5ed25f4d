/* STM32F1 port layer, register level; board.h has the pin map and QEMU's gaps. */
#include "port.h"

#include "board.h"
#include "stm32f1.h"

volatile uint32_t port_ms;
volatile uint32_t port_rx_dropped;
volatile uint32_t port_uart_overruns;
uint32_t port_tx_dropped;

/* Rings: one producer, one consumer each; 8-bit indices wrap by themselves. */
static volatile uint8_t rx_buf[256];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t tx_buf[256];
static volatile uint8_t tx_head, tx_tail;

#if !BOARD_TIMER_READBACK
static uint16_t ccr_copy[2]; /* QEMU: the model's CCR registers read 0 */
#endif

static int wait_set(volatile uint32_t *reg, uint32_t mask, uint32_t want)
{
    for (uint32_t i = 0; i < 200000u; i++)
        if ((*reg & mask) == want)
            return 1;
    return 0;
}

static void clocks_init(port_clocks_t *clk)
{
    clk->hse_failed = 0;
#if BOARD_HAS_CLOCK_TREE
    clk->iwdg_reset = (RCC_CSR & RCC_CSR_IWDGRSTF) != 0;
    RCC_CSR |= RCC_CSR_RMVF;
    RCC_CR |= RCC_CR_HSEON;
    if (wait_set(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        FLASH_ACR = FLASH_ACR_PRFTBE | FLASH_ACR_LATENCY_2;
        RCC_CFGR = RCC_CFGR_PLLMUL9 | RCC_CFGR_PLLSRC_HSE | RCC_CFGR_PPRE1_DIV2;
        RCC_CR |= RCC_CR_PLLON;
        if (wait_set(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) {
            RCC_CFGR |= RCC_CFGR_SW_PLL;
            if (wait_set(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) {
                clk->sysclk_hz = 72000000u;
                clk->usart_clk_hz = 72000000u;
                clk->tim_clk_hz = 72000000u; /* APB1 36 MHz, timers x2 */
                return;
            }
        }
    }
    /* No crystal (or no PLL lock): stay on HSI 8 MHz, every bus undivided. */
    RCC_CFGR = 0;
    clk->hse_failed = 1;
    clk->sysclk_hz = clk->usart_clk_hz = clk->tim_clk_hz = 8000000u;
#else
    clk->iwdg_reset = 0;
    clk->sysclk_hz = clk->usart_clk_hz = clk->tim_clk_hz = BOARD_SYSCLK_HZ;
#endif
}

static void gpio_mode(uint32_t base, unsigned pin, uint32_t mode)
{
    volatile uint32_t *cr = pin < 8 ? &GPIO_CRL(base) : &GPIO_CRH(base);
    unsigned shift = (pin & 7u) * 4u;
    *cr = (*cr & ~(0xFu << shift)) | (mode << shift);
}

void port_pwm_set(uint16_t left_us, uint16_t right_us)
{
    TIM3_CCR1 = left_us; /* 1 MHz tick: one count per us, takes effect at the next period */
    TIM3_CCR2 = right_us;
#if !BOARD_TIMER_READBACK
    ccr_copy[0] = left_us;
    ccr_copy[1] = right_us;
#endif
}

void port_pwm_readback(uint16_t out[2])
{
#if BOARD_TIMER_READBACK
    out[0] = (uint16_t)TIM3_CCR1;
    out[1] = (uint16_t)TIM3_CCR2;
#else
    out[0] = ccr_copy[0];
    out[1] = ccr_copy[1];
#endif
}

static void pwm_init(const port_clocks_t *clk, uint16_t neutral_us)
{
    RCC_APB1ENR |= RCC_APB1ENR_TIM3EN;
    TIM3_PSC = clk->tim_clk_hz / 1000000u - 1u;
    TIM3_ARR = 1000000u / BOARD_PWM_HZ - 1u;
    TIM3_CCMR1 = TIM_CCMR1_OC1M_PWM1 | TIM_CCMR1_OC1PE | TIM_CCMR1_OC2M_PWM1 | TIM_CCMR1_OC2PE;
    port_pwm_set(neutral_us, neutral_us);
    TIM3_CCER = TIM_CCER_CC1E | TIM_CCER_CC2E;
    TIM3_EGR = TIM_EGR_UG; /* load PSC, ARR and the neutral CCRs before the first period */
    TIM3_CR1 = TIM_CR1_ARPE | TIM_CR1_CEN;
    gpio_mode(GPIOA_BASE, 6, GPIO_MODE_AF_PP_50MHZ);
    gpio_mode(GPIOA_BASE, 7, GPIO_MODE_AF_PP_50MHZ);
}

static void usart_init(const port_clocks_t *clk)
{
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    gpio_mode(GPIOA_BASE, 9, GPIO_MODE_AF_PP_50MHZ);
    gpio_mode(GPIOA_BASE, 10, GPIO_MODE_IN_PULL);
    GPIO_BSRR(GPIOA_BASE) = 1u << 10; /* pull-up: an unplugged RX idles high, not as zero bytes */
    USART1_BRR = (clk->usart_clk_hz + BOARD_BAUD / 2u) / BOARD_BAUD; /* 16x oversampling: mantissa.fraction */
    USART1_CR1 = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_IPR_BYTE(USART1_IRQN) = 0x40u;
    NVIC_ISER(USART1_IRQN / 32u) = 1u << (USART1_IRQN % 32u);
}

void USART1_IRQHandler(void)
{
    uint32_t sr = USART1_SR;
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        uint8_t b = (uint8_t)USART1_DR; /* reading SR then DR clears RXNE and ORE */
        if (sr & USART_SR_ORE)
            port_uart_overruns++;
        if (sr & USART_SR_RXNE) {
            uint8_t next = (uint8_t)(rx_head + 1u);
            if (next == rx_tail) {
                port_rx_dropped++;
            } else {
                rx_buf[rx_head] = b;
                rx_head = next;
            }
        }
    }
    if ((USART1_CR1 & USART_CR1_TXEIE) && (sr & USART_SR_TXE)) {
        if (tx_tail != tx_head) {
            USART1_DR = tx_buf[tx_tail];
            tx_tail = (uint8_t)(tx_tail + 1u);
        } else {
            USART1_CR1 &= ~USART_CR1_TXEIE;
        }
    }
}

void port_idle(void)
{
    /* With interrupts masked, a byte that arrived after the main loop's last look is still
     * seen here, and WFI wakes on an interrupt pending behind PRIMASK: no sleeping on a byte. */
    irq_disable();
    if (rx_tail == rx_head)
        wait_for_interrupt();
    irq_enable();
}

int port_rx_pop(uint8_t *b)
{
    if (rx_tail == rx_head)
        return 0;
    *b = rx_buf[rx_tail];
    rx_tail = (uint8_t)(rx_tail + 1u);
    return 1;
}

int port_tx_frame(const uint8_t *p, uint32_t n)
{
    uint8_t used = (uint8_t)(tx_head - tx_tail);
    if (n > 255u - used) {
        port_tx_dropped++;
        return 0;
    }
    uint8_t h = tx_head;
    for (uint32_t i = 0; i < n; i++)
        tx_buf[(uint8_t)(h + i)] = p[i];
    tx_head = (uint8_t)(h + n);
    port_tx_pump();
    return 1;
}

/* Start (or keep) the transmission going: write while the data register is free, leave the
 * rest to the TXE interrupt. On the F103 this writes two bytes and the interrupt sends the
 * rest. QEMU 7.2's USART never raises TXE interrupts (its CR1 write only checks RXNE) and its
 * TXE is always set, so there this loop sends the whole frame at once. */
void port_tx_pump(void)
{
    irq_disable();
    while (tx_tail != tx_head && (USART1_SR & USART_SR_TXE)) {
        USART1_DR = tx_buf[tx_tail];
        tx_tail = (uint8_t)(tx_tail + 1u);
    }
    if (tx_tail != tx_head)
        USART1_CR1 |= USART_CR1_TXEIE;
    irq_enable();
}

static uint32_t ticks_per_ms;

void SysTick_Handler(void)
{
    port_ms += BOARD_TICK_MS;
}

uint32_t port_now_ms(void)
{
    uint32_t ms, val;
    do { /* a tick in between re-reads both */
        ms = port_ms;
        val = SYST_CVR;
    } while (ms != port_ms);
    return ms + (SYST_RVR - val) / ticks_per_ms;
}

static void leds_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_IOPAEN | RCC_APB2ENR_IOPBEN | RCC_APB2ENR_AFIOEN;
    gpio_mode(GPIOB_BASE, 12, GPIO_MODE_OUT_PP_2MHZ);
    gpio_mode(GPIOB_BASE, 13, GPIO_MODE_OUT_PP_2MHZ);
}

void port_leds(int green, int red)
{
    GPIO_BSRR(GPIOB_BASE) = (green ? 1u << 12 : 1u << 28) | (red ? 1u << 13 : 1u << 29);
}

static void iwdg_init(void)
{
    IWDG_KR = IWDG_KEY_START; /* starts the LSI too */
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = 3u;   /* LSI / 32: 1.25 kHz at 40 kHz */
    IWDG_RLR = 312u; /* ~250 ms (166..333 ms over the LSI's range) */
    wait_set(&IWDG_SR, 0x3u, 0u);
    IWDG_KR = IWDG_KEY_RELOAD;
}

void port_watchdog_refresh(void)
{
    IWDG_KR = IWDG_KEY_RELOAD;
}

uint16_t port_supply_mv(void)
{
    return 0;
}

void port_init(port_clocks_t *clk, uint16_t pwm_neutral_us)
{
    clocks_init(clk);
    leds_init();
    pwm_init(clk, pwm_neutral_us); /* neutral from the first period on */
    usart_init(clk);
    ticks_per_ms = clk->sysclk_hz / 1000u;
    SYST_RVR = ticks_per_ms * BOARD_TICK_MS - 1u;
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE_CPU;
    iwdg_init();
    irq_enable();
}

/* Any fault: force the compare registers to neutral and stop; the IWDG resets the MCU. */
void Fault_Handler(void)
{
    irq_disable();
    TIM3_CCR1 = 1500u;
    TIM3_CCR2 = 1500u;
    for (;;) {
    }
}
