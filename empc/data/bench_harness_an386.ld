/* empc bench: linker script for qemu's mps2-an386 (Cortex-M4F).
 * Memory map of the AN386 FPGA image as qemu models it: ZBT SSRAM1 (code, 4 MiB) at 0x00000000,
 * ZBT SSRAM2/3 (data, 4 MiB) at 0x20000000. Code runs from SSRAM at zero wait states.
 * .ramcode: functions and tables placed in RAM (EMPC_RAMFUNC -> .ramfunc, EMPC_RAMDATA ->
 * .ramdata, and for the bench's SRAM variant the hot input sections it lists at the marker
 * below), loaded from flash and copied at reset. It comes before .text so that its input
 * sections are not taken by *(.text*). */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

STACK_SIZE = 0x10000;

SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .ramcode : {
        . = ALIGN(4);
        _sramcode = .;
        *(.ramfunc*)
        *(.ramdata*)
        /* EMPC_BENCH_HOT_SECTIONS */
        . = ALIGN(4);
        _eramcode = .;
    } > RAM AT > FLASH
    _siramcode = LOADADDR(.ramcode);
    .text : {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM
    .heap (NOLOAD) : {
        . = ALIGN(8);
        _heap_start = .;
    } > RAM
    _stack_top = ORIGIN(RAM) + LENGTH(RAM);
    _stack_limit = _stack_top - STACK_SIZE;
    _heap_end = _stack_limit;
}
