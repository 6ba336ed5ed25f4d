/* STM32F103RC: 256 KB flash, 48 KB SRAM. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 256K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 48K
}
__stack_size = 2048;
INCLUDE stm32f1.ld.inc
