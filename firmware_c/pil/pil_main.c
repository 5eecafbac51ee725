/* pil_main.c - the PIL image's main loop: the firmware tick (eha_controller.c, unchanged)
 * behind the board's UART, in the project's serial framing, for a host that runs the session.
 *
 * Board: QEMU's mps2-an386 (Arm MPS2 with the AN386 image: Cortex-M4, FPv4-SP FPU). UART0 is
 * a CMSDK APB UART at 0x40004000, timer 0 a CMSDK APB timer at 0x40000000, both clocked at
 * the board's 25 MHz PCLK (Arm DDI 0479, Cortex-M System Design Kit TRM: APB UART 4.3, APB
 * timer 4.2). No interrupt is taken: the UART's receive interrupt only wakes the core (uart_get).
 *
 * Framing: COBS(payload | crc16_be) 0x00, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over
 * the payload: the framing of hil/transport/seriallink.py, with a payload of its own. The
 * payload's first byte is the request; the reply's is the same letter in lower case:
 *   'H'                        -> 'h' protocol u32, input bytes u32, output bytes u32,
 *                                 eha_layout() u32[EHA_LAYOUT_N], FPSCR as read u32, timer Hz u32,
 *                                 timer reading overhead (ticks) u32, stack bytes u32, build id
 *   'I' policy i32             -> 'i' eha_init's result i32, output block
 *   'R'                        -> 'r' output block                      (eha_reset)
 *   'F'                        -> 'f' output block                      (eha_internal_fault)
 *   'S' PIL_INPUTS             -> 's' timer ticks u32, stack bytes u32, output block (eha_step)
 *   'L' f_des, v_rel, x2_dot   -> 'l' eha_law's code i32, output block (three IEEE doubles)
 *   'M' on u8                  -> 'm' (stack painting around each step on / off)
 *   anything else              -> 'e' reason u8, request u8
 * Integers are little-endian. The output block is the first bytes of eha_controller_t, up to
 * its state (the block eha_layout() describes), sent as they are in memory.
 *
 * Instructions per tick: timer 0 counts down at 25 MHz of QEMU's virtual clock; under
 * `-icount shift=0` the virtual clock advances 1 ns per instruction, so a reading before and
 * after eha_step gives the instructions of the step, 40 to a timer tick. The reply carries the
 * raw ticks; the host converts them (hil/controller/pil.py).
 *
 * Stack: painted with PIL_PAINT below the step's caller before the step, scanned from the
 * bottom after it; the reply carries the bytes the step dirtied.
 */
#include <stddef.h>
#include <stdint.h>

#include "eha_controller.h"
#include "pil.h"

/* The step request's inputs in wire order: name, C type, count. They are eha_step's inputs;
 * a new input is one line here and one in PIL_INPUTS of hil/controller/pil.py (and its
 * place in the eha_step call below). */
#define PIL_INPUTS(X)            \
    X(adc_status, int32_t, 1)    \
    X(counts, uint16_t, EHA_NCH) \
    X(speed_status, int32_t, 1)  \
    X(speed_raw, uint16_t, 1)    \
    X(mode_status, int32_t, 1)   \
    X(mode_raw, uint8_t, 1)

#define PIL_FIELD(name, type, n) type name[n];
typedef struct {
    PIL_INPUTS(PIL_FIELD)
} pil_inputs_t;
#define PIL_FIELD_BYTES(name, type, n) + (sizeof(type) * (n))
#define PIL_INPUT_BYTES (0u PIL_INPUTS(PIL_FIELD_BYTES))

#define PIL_OUTPUT_BYTES (offsetof(eha_controller_t, policy))
#define PIL_MAX_PAYLOAD 160u
#define PIL_MAX_ENCODED (PIL_MAX_PAYLOAD + 2u + 2u + (PIL_MAX_PAYLOAD + 2u) / 254u + 1u)

#define PIL_ERR_COBS 1u
#define PIL_ERR_CRC 2u
#define PIL_ERR_UNKNOWN 3u
#define PIL_ERR_LENGTH 4u
#define PIL_ERR_OVERLONG 5u
#define PIL_ERR_NO_INIT 6u

/* CMSDK APB UART 0 */
#define UART_DATA (*(volatile uint32_t *)0x40004000u)
#define UART_STATE (*(volatile uint32_t *)0x40004004u)
#define UART_CTRL (*(volatile uint32_t *)0x40004008u)
#define UART_INTCLEAR (*(volatile uint32_t *)0x4000400Cu)
#define UART_BAUDDIV (*(volatile uint32_t *)0x40004010u)
#define UART_STATE_TX_FULL 0x1u
#define UART_STATE_RX_FULL 0x2u
#define UART_CTRL_TX_RX_RXIRQ 0xBu     /* TX enable, RX enable, RX interrupt enable */
#define UART_INT_RX 0x2u
#define UART0_RX_IRQ 0u                /* the NVIC line of UART 0's receive interrupt on the AN386 */

/* NVIC: the receive interrupt is enabled but masked (PRIMASK), so it only wakes WFI */
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)
#define NVIC_ICPR0 (*(volatile uint32_t *)0xE000E280u)

/* CMSDK APB timer 0 */
#define TIMER_CTRL (*(volatile uint32_t *)0x40000000u)
#define TIMER_VALUE (*(volatile uint32_t *)0x40000004u)
#define TIMER_RELOAD (*(volatile uint32_t *)0x40000008u)
#define TIMER_HZ 25000000u

/* System control block: the fault status registers a crash reply carries */
#define SCB_CFSR (*(volatile uint32_t *)0xE000ED28u)
#define SCB_HFSR (*(volatile uint32_t *)0xE000ED2Cu)
#define SCB_MMFAR (*(volatile uint32_t *)0xE000ED34u)
#define SCB_BFAR (*(volatile uint32_t *)0xE000ED38u)

#define PIL_PAINT 0xA5C3E10Fu

extern uint32_t __stack_bottom[];
extern uint32_t __stack_top[];

static eha_controller_t ctl;
static int32_t ctl_ready;
static int32_t measure_stack;
static uint32_t timer_overhead;
static uint8_t rx_raw[PIL_MAX_ENCODED];
static uint8_t rx[PIL_MAX_ENCODED];
static uint8_t tx[PIL_MAX_PAYLOAD + 2u];
static uint8_t tx_enc[PIL_MAX_ENCODED];

/* ------------------------------------------------------------------ UART */

static void uart_init(void)
{
    __asm volatile("cpsid i" ::: "memory");
    UART_BAUDDIV = 16u;          /* the least divider the UART accepts */
    UART_CTRL = UART_CTRL_TX_RX_RXIRQ;
    NVIC_ISER0 = 1u << UART0_RX_IRQ;
}

static void uart_put(uint8_t b)
{
    while ((UART_STATE & UART_STATE_TX_FULL) != 0u) {
    }
    UART_DATA = b;
}

/* One received byte. The core sleeps (WFI) until the receive interrupt is pending: it is
 * enabled in the NVIC but masked by PRIMASK, so it wakes the core without being taken. An idle
 * core lets the emulator deliver the next byte at once, where a polling loop would hold it
 * until its time slice ends. */
static uint8_t uart_get(void)
{
    uint8_t b;
    while ((UART_STATE & UART_STATE_RX_FULL) == 0u) {
        __asm volatile("wfi" ::: "memory");
    }
    b = (uint8_t)(UART_DATA & 0xFFu);
    UART_INTCLEAR = UART_INT_RX;
    NVIC_ICPR0 = 1u << UART0_RX_IRQ;
    return b;
}

/* ------------------------------------------------------------------ framing */

static uint16_t crc16(const uint8_t *p, uint32_t n)
{
    uint16_t crc = 0xFFFFu;
    uint32_t i;
    uint32_t b;
    for (i = 0u; i < n; i++) {
        crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)p[i] << 8));
        for (b = 0u; b < 8u; b++) {
            crc = ((crc & 0x8000u) != 0u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
        }
    }
    return crc;
}

/* COBS-decodes n bytes of src into dst; the decoded length, or -1 for a bad code. */
static int32_t cobs_decode(const uint8_t *src, uint32_t n, uint8_t *dst)
{
    uint32_t i = 0u;
    uint32_t o = 0u;
    while (i < n) {
        uint32_t code = src[i];
        uint32_t end = i + code;
        uint32_t j;
        if (code == 0u || end > n) {
            return -1;
        }
        for (j = i + 1u; j < end; j++) {
            dst[o] = src[j];
            o++;
        }
        i = end;
        if (code != 255u && i < n) {
            dst[o] = 0u;
            o++;
        }
    }
    return (int32_t)o;
}

/* Sends tx[0..n) with its CRC-16 as one COBS frame. */
static void send_frame(uint32_t n)
{
    uint16_t crc = crc16(tx, n);
    uint32_t i;
    uint32_t o = 1u;
    uint32_t code_at = 0u;
    uint8_t code = 1u;
    tx[n] = (uint8_t)(crc >> 8);
    tx[n + 1u] = (uint8_t)(crc & 0xFFu);
    n += 2u;
    for (i = 0u; i < n; i++) {
        if (tx[i] == 0u) {
            tx_enc[code_at] = code;
            code_at = o;
            o++;
            code = 1u;
        } else {
            tx_enc[o] = tx[i];
            o++;
            code++;
            if (code == 255u) {
                tx_enc[code_at] = code;
                code_at = o;
                o++;
                code = 1u;
            }
        }
    }
    tx_enc[code_at] = code;
    for (i = 0u; i < o; i++) {
        uart_put(tx_enc[i]);
    }
    uart_put(0u);
}

/* Reads one frame up to its delimiter into rx_raw; its length, or -1 when overlong. */
static int32_t recv_frame(void)
{
    uint32_t n = 0u;
    int32_t overlong = 0;
    for (;;) {
        uint8_t b = uart_get();
        if (b == 0u) {
            return (overlong != 0) ? -1 : (int32_t)n;
        }
        if (n < PIL_MAX_ENCODED) {
            rx_raw[n] = b;
            n++;
        } else {
            overlong = 1;
        }
    }
}

static uint32_t put_u32(uint32_t at, uint32_t v)
{
    tx[at] = (uint8_t)(v & 0xFFu);
    tx[at + 1u] = (uint8_t)((v >> 8) & 0xFFu);
    tx[at + 2u] = (uint8_t)((v >> 16) & 0xFFu);
    tx[at + 3u] = (uint8_t)(v >> 24);
    return at + 4u;
}

static uint32_t get_le(const uint8_t **p, uint32_t size)
{
    uint32_t v = 0u;
    uint32_t i;
    for (i = 0u; i < size; i++) {
        v |= (uint32_t)(*p)[i] << (8u * i);
    }
    *p += size;
    return v;
}

static uint32_t put_outputs(uint32_t at)
{
    const uint8_t *block = (const uint8_t *)&ctl;
    uint32_t i;
    for (i = 0u; i < (uint32_t)PIL_OUTPUT_BYTES; i++) {
        tx[at + i] = block[i];
    }
    return at + (uint32_t)PIL_OUTPUT_BYTES;
}

static void send_error(uint8_t reason, uint8_t request)
{
    tx[0] = (uint8_t)PIL_REPLY_ERROR;
    tx[1] = reason;
    tx[2] = request;
    send_frame(3u);
}

/* ------------------------------------------------------------------ measurement */

static uint32_t read_sp(void)
{
    uint32_t sp;
    __asm volatile("mov %0, sp" : "=r"(sp));
    return sp;
}

/* The lowest stack word that is not paint (the stack grows down from __stack_top). */
static volatile uint32_t *stack_low_water(void)
{
    volatile uint32_t *p = (volatile uint32_t *)__stack_bottom;
    while (p < (volatile uint32_t *)__stack_top && *p == PIL_PAINT) {
        p++;
    }
    return p;
}

/* ------------------------------------------------------------------ requests */

static void handle_hello(void)
{
    uint32_t layout[EHA_LAYOUT_N];
    uint32_t at = 1u;
    uint32_t fpscr;
    uint32_t i;
    const char *id = eha_build_id();
    __asm volatile("vmrs %0, fpscr" : "=r"(fpscr));
    eha_layout(layout);
    tx[0] = (uint8_t)'h';
    at = put_u32(at, PIL_PROTOCOL);
    at = put_u32(at, (uint32_t)PIL_INPUT_BYTES);
    at = put_u32(at, (uint32_t)PIL_OUTPUT_BYTES);
    for (i = 0u; i < (uint32_t)EHA_LAYOUT_N; i++) {
        at = put_u32(at, layout[i]);
    }
    at = put_u32(at, fpscr);
    at = put_u32(at, TIMER_HZ);
    at = put_u32(at, timer_overhead);
    at = put_u32(at, (uint32_t)((uintptr_t)__stack_top - (uintptr_t)__stack_bottom));
    for (i = 0u; id[i] != '\0' && at < PIL_MAX_PAYLOAD; i++) {
        tx[at] = (uint8_t)id[i];
        at++;
    }
    send_frame(at);
}

static void handle_step(const uint8_t *body)
{
    pil_inputs_t in;
    const uint8_t *p = body;
    uint32_t i;
    uint32_t t0;
    uint32_t t1;
    uint32_t sp;
    uint32_t used = 0u;
#define PIL_DECODE(name, type, n)                          \
    for (i = 0u; i < (uint32_t)(n); i++) {                 \
        in.name[i] = (type)get_le(&p, (uint32_t)sizeof(type)); \
    }
    PIL_INPUTS(PIL_DECODE)
#undef PIL_DECODE
    sp = read_sp();
    if (measure_stack != 0) {
        /* paint from the lowest word anything dirtied up to this frame */
        volatile uint32_t *w = stack_low_water();
        while ((uint32_t)(uintptr_t)w < sp) {
            *w = PIL_PAINT;
            w++;
        }
    }
    t0 = TIMER_VALUE;
    (void)eha_step(&ctl, in.adc_status[0], in.counts, in.speed_status[0], in.speed_raw[0], in.mode_status[0],
                   in.mode_raw[0]);
    t1 = TIMER_VALUE;
    if (measure_stack != 0) {
        used = sp - (uint32_t)(uintptr_t)stack_low_water();
    }
    tx[0] = (uint8_t)'s';
    (void)put_u32(1u, t0 - t1 - timer_overhead);      /* a down counter; wraps every 171 s */
    (void)put_u32(5u, used);
    send_frame(put_outputs(9u));
}

static void handle_law(const uint8_t *body)
{
    double d[3];
    uint8_t *dp = (uint8_t *)d;
    uint32_t i;
    int32_t code;
    for (i = 0u; i < (uint32_t)sizeof d; i++) {
        dp[i] = body[i];
    }
    code = eha_law(&ctl, d[0], d[1], d[2]);
    tx[0] = (uint8_t)'l';
    (void)put_u32(1u, (uint32_t)code);
    send_frame(put_outputs(5u));
}

static void dispatch(const uint8_t *req, uint32_t n)
{
    uint8_t type = req[0];
    const uint8_t *body = &req[1];
    uint32_t len = n - 1u;
    if (type == (uint8_t)PIL_REQ_HELLO && len == 0u) {
        handle_hello();
    } else if (type == (uint8_t)PIL_REQ_INIT && len == 4u) {
        const uint8_t *p = body;
        int32_t rc = eha_init(&ctl, (int32_t)get_le(&p, 4u));
        if (rc == 0) {
            ctl_ready = 1;
        }
        tx[0] = (uint8_t)'i';
        (void)put_u32(1u, (uint32_t)rc);
        send_frame(put_outputs(5u));
    } else if (type == (uint8_t)PIL_REQ_MEASURE && len == 1u) {
        measure_stack = (body[0] != 0u) ? 1 : 0;
        tx[0] = (uint8_t)'m';
        send_frame(1u);
    } else if (type != (uint8_t)PIL_REQ_RESET && type != (uint8_t)PIL_REQ_FAULT && type != (uint8_t)PIL_REQ_STEP
               && type != (uint8_t)PIL_REQ_LAW) {
        send_error(PIL_ERR_UNKNOWN, type);
    } else if (ctl_ready == 0) {
        send_error(PIL_ERR_NO_INIT, type);
    } else if (type == (uint8_t)PIL_REQ_STEP) {
        if (len != (uint32_t)PIL_INPUT_BYTES) {
            send_error(PIL_ERR_LENGTH, type);
        } else {
            handle_step(body);
        }
    } else if (type == (uint8_t)PIL_REQ_LAW) {
        if (len != 24u) {
            send_error(PIL_ERR_LENGTH, type);
        } else {
            handle_law(body);
        }
    } else if (len != 0u) {
        send_error(PIL_ERR_LENGTH, type);
    } else {
        if (type == (uint8_t)PIL_REQ_RESET) {
            eha_reset(&ctl);
        } else {
            eha_internal_fault(&ctl);
        }
        tx[0] = (uint8_t)(type == (uint8_t)PIL_REQ_RESET ? 'r' : 'f');
        send_frame(put_outputs(1u));
    }
}

void pil_fault(uint32_t kind)
{
    uint32_t at = 1u;
    tx[0] = (uint8_t)PIL_REPLY_CRASH;
    at = put_u32(at, kind);
    at = put_u32(at, SCB_CFSR);
    at = put_u32(at, SCB_HFSR);
    at = put_u32(at, SCB_MMFAR);
    at = put_u32(at, SCB_BFAR);
    send_frame(at);
    for (;;) {
    }
}

void pil_main(void)
{
    volatile uint32_t *w;
    uint32_t t0;
    uint32_t t1;
    uint32_t sp = read_sp();
    for (w = (volatile uint32_t *)__stack_bottom; (uint32_t)(uintptr_t)w < sp - 64u; w++) {
        *w = PIL_PAINT;
    }
    TIMER_RELOAD = 0xFFFFFFFFu;
    TIMER_VALUE = 0xFFFFFFFFu;
    TIMER_CTRL = 1u;
    t0 = TIMER_VALUE;
    t1 = TIMER_VALUE;
    timer_overhead = t0 - t1;
    uart_init();
    for (;;) {
        int32_t raw = recv_frame();
        int32_t n;
        if (raw < 0) {
            send_error(PIL_ERR_OVERLONG, 0u);
            continue;
        }
        if (raw == 0) {
            continue;
        }
        n = cobs_decode(rx_raw, (uint32_t)raw, rx);
        if (n < 0) {
            send_error(PIL_ERR_COBS, 0u);
        } else if (n < 3 || crc16(rx, (uint32_t)n - 2u) != (uint16_t)(((uint16_t)rx[n - 2] << 8) | rx[n - 1])) {
            send_error(PIL_ERR_CRC, 0u);
        } else {
            dispatch(rx, (uint32_t)n - 2u);
        }
    }
}
