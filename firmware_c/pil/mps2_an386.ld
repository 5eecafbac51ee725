/* mps2_an386.ld - the memory map of the PIL image on Arm's MPS2 board with the AN386 FPGA
 * image (Cortex-M4 with FPU), as QEMU's mps2-an386 machine models it (Arm DAI 0386, "AN386
 * Cortex-M4 Version", the memory map): 4 MiB of ZBT SSRAM at 0x00000000 that the board boots
 * from, standing in for flash here, and 4 MiB at 0x20000000 for data.
 *
 * FLASH holds the vector table, the code, the read-only data and the initial values of .data
 * (copied to RAM by the reset handler); RAM holds .data, .bss and the stack, whose bounds the
 * image paints and scans (pil_main.c). The sizes of the regions the image uses are what
 * `make c-check` reports as flash and RAM.
 */
ENTRY(pil_reset_handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

PIL_STACK_BYTES = 16K;

SECTIONS
{
    .vectors : ALIGN(128)
    {
        KEEP(*(.vectors))
    } > FLASH

    .text :
    {
        *(.text .text.*)
    } > FLASH

    .rodata :
    {
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    /* unwind tables: none are emitted (-fno-unwind-tables), libgcc may still carry an index */
    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    .data : ALIGN(8)
    {
        __data_start = .;
        *(.data .data.*)
        . = ALIGN(8);
        __data_end = .;
    } > RAM AT > FLASH
    __data_load = LOADADDR(.data);

    .bss (NOLOAD) : ALIGN(8)
    {
        __bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(8);
        __bss_end = .;
    } > RAM

    .stack (NOLOAD) : ALIGN(8)
    {
        __stack_bottom = .;
        . += PIL_STACK_BYTES;
        __stack_top = .;
    } > RAM

    /DISCARD/ :
    {
        *(.comment .note* .ARM.attributes.discarded)
    }
}
