/* Sections shared by both STM32F1 memory maps; MEMORY and __stack_size come first. */
ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : { *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : { . = ALIGN(4); _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
    .bss (NOLOAD) : { . = ALIGN(4); _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
    /* Reserved for the stack (it grows down from _estack); the link fails if RAM runs out. */
    .stack (NOLOAD) : { . = ALIGN(8); . = . + __stack_size; } > RAM
    /DISCARD/ : { *(.ARM.attributes) *(.comment) }
}
ASSERT(_ebss + __stack_size <= _estack, "RAM overflow: no room for the stack")
