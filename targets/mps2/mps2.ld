/*
 * Memory map of the ARM MPS2 boards as QEMU models them (mps2-an386: Cortex-M4F,
 * mps2-an500: Cortex-M7): 4 MB of SSRAM at 0x00000000 from which the core boots (it plays
 * the flash here), 4 MB of SSRAM at 0x20000000 for data. The vector table comes first;
 * initialised data is stored after the code and copied to RAM by the reset handler
 * (startup.c), as from real flash. The stack grows down from the top of RAM; the heap
 * (only newlib's stdio uses it, never the core) grows up from the end of .bss.
 */
ENTRY(osp_reset_handler)

MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 4M
}

STACK_SIZE = 64K;

SECTIONS
{
    .text :
    {
        KEEP(*(.vectors))
        *(.text .text.*)
        *(.rodata .rodata.*)
        KEEP(*(.init)) KEEP(*(.fini))
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    .data : ALIGN(8)
    {
        __data_start__ = .;
        *(.data .data.*)
        . = ALIGN(8);
        __data_end__ = .;
    } > RAM AT > FLASH
    __data_load__ = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(8)
    {
        __bss_start__ = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(8);
        __bss_end__ = .;
    } > RAM

    end = .;                 /* start of newlib's heap (_sbrk) */
    __stack_limit__ = ORIGIN(RAM) + LENGTH(RAM) - STACK_SIZE;
    __stack_top__ = ORIGIN(RAM) + LENGTH(RAM);
    ASSERT(end <= __stack_limit__, "RAM overflow: data and bss reach into the stack")
}
