/* Memory layout of the Stellaris LM3S6965 (Cortex-M3): 256 KiB flash at 0, 64 KiB SRAM at 0x20000000.
 * The Cortex-M0+ build links with the same script (its code and data are what is being sized). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 256K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 64K
}

STACK_SIZE = DEFINED(STACK_SIZE) ? STACK_SIZE : 1024;

ENTRY(reset_handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _data_load = LOADADDR(.data);
    .data :
    {
        _data_start = .;
        *(.data*)
        . = ALIGN(4);
        _data_end = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) :
    {
        _bss_start = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _bss_end = .;
    } > RAM

    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        _stack_bottom = .;
        . = . + STACK_SIZE;
        _stack_top = .;
    } > RAM

    /DISCARD/ : { *(.ARM.attributes) *(.comment) }
}
