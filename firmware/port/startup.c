/* Cortex-M3 vector table and reset handler for the STM32F1 (no vendor start-up code). */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);
void Reset_Handler(void);
void Fault_Handler(void);
void SysTick_Handler(void);
void USART1_IRQHandler(void);

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata)
        *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;)
        *dst++ = 0;
    main();
    Fault_Handler();
}

/* 16 core exceptions + 60 IRQs (STM32F103 high density; the F100 uses the first 56).
 * Everything but reset, SysTick and USART1 is a fault: neutral, then the IWDG resets. */
#define VECTORS (16 + 60)
__attribute__((section(".isr_vector"), used)) const uintptr_t vector_table[VECTORS] = {
    [0] = (uintptr_t)&_estack,
    [1] = (uintptr_t)Reset_Handler,
    [2 ... 14] = (uintptr_t)Fault_Handler,
    [15] = (uintptr_t)SysTick_Handler,
    [16 ... 16 + 36] = (uintptr_t)Fault_Handler,
    [16 + 37] = (uintptr_t)USART1_IRQHandler,
    [16 + 38 ... VECTORS - 1] = (uintptr_t)Fault_Handler,
};
