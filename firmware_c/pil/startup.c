/* startup.c - the reset path of the PIL image on QEMU's mps2-an386 (a Cortex-M4 with the
 * FPv4-SP single-precision FPU): the vector table, the reset handler and the fault handlers.
 * No C library: memcpy and memset are in mem.c, the soft-double routines in libgcc.
 *
 * The reset handler, before any C of the firmware runs:
 *  1. grants CP10 and CP11 (the FPU) full access in CPACR, then DSB and ISB, so that the first
 *     floating-point instruction after it sees the FPU enabled (Armv7-M ARM, B3.2.20);
 *  2. sets FPSCR to PIL_FPSCR: round to nearest even (RMode 00), flush-to-zero off (FZ 0),
 *     default NaN off (DN 0, a NaN operand propagates quieted, as IEEE 754 recommends),
 *     alternative half precision off, all cumulative exception flags clear; and FPDSCR, the
 *     value an exception handler's FPSCR starts from, to the same (docs/firmware-arithmetic.md);
 *  3. copies .data from its load address in flash and zeroes .bss;
 *  4. calls pil_main(), which never returns.
 * The fault handlers report the fault status registers over the UART (pil_fault) and stop.
 */
#include <stdint.h>

#include "pil.h"

extern uint32_t __data_start[];
extern uint32_t __data_end[];
extern uint32_t __data_load[];
extern uint32_t __bss_start[];
extern uint32_t __bss_end[];
extern uint32_t __stack_top[];

#define CPACR (*(volatile uint32_t *)0xE000ED88u)
#define FPDSCR (*(volatile uint32_t *)0xE000EF3Cu)
#define CPACR_CP10_CP11_FULL (0xFu << 20)

void pil_reset_handler(void);
void pil_default_handler(void);
void pil_hardfault_handler(void);

typedef void (*pil_vector_t)(void);

/* Armv7-M vector table: the initial stack pointer, then the exceptions 1..15 (the board's
 * interrupts are never enabled, so the table stops at SysTick). */
__attribute__((section(".vectors"), used)) static const pil_vector_t vectors[16] = {
    (pil_vector_t)(uintptr_t)__stack_top,
    pil_reset_handler,
    pil_default_handler,     /* NMI */
    pil_hardfault_handler,   /* HardFault */
    pil_hardfault_handler,   /* MemManage */
    pil_hardfault_handler,   /* BusFault */
    pil_hardfault_handler,   /* UsageFault */
    0, 0, 0, 0,
    pil_default_handler,     /* SVCall */
    pil_default_handler,     /* DebugMonitor */
    0,
    pil_default_handler,     /* PendSV */
    pil_default_handler,     /* SysTick */
};

void pil_reset_handler(void)
{
    uint32_t *src;
    uint32_t *dst;
    uint32_t fpscr = PIL_FPSCR;

    CPACR |= CPACR_CP10_CP11_FULL;
    __asm volatile("dsb\n\tisb" ::: "memory");
    __asm volatile("vmsr fpscr, %0" : : "r"(fpscr) : "memory");
    FPDSCR = PIL_FPSCR;

    src = __data_load;
    for (dst = __data_start; dst < __data_end; dst++) {
        *dst = *src;
        src++;
    }
    for (dst = __bss_start; dst < __bss_end; dst++) {
        *dst = 0u;
    }
    pil_main();
}

void pil_default_handler(void)
{
    pil_fault(0u);
}

void pil_hardfault_handler(void)
{
    pil_fault(1u);
}
