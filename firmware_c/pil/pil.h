/* pil.h - the PIL image's own declarations (startup.c, pil_main.c). The request and reply
 * frames are described in pil_main.c and docs/firmware.md ("Processor in the loop"). */
#ifndef EHA_PIL_H
#define EHA_PIL_H

#include <stdint.h>

/* FPSCR at reset: RMode 00 (round to nearest even), FZ 0 (no flush to zero), DN 0 (NaNs
 * propagate), AHP 0, no exception flag set. The hello reply reports the register as read. */
#define PIL_FPSCR 0x00000000u

/* The request frames and their replies (the first byte of a frame's payload). */
#define PIL_REQ_HELLO 'H'
#define PIL_REQ_INIT 'I'
#define PIL_REQ_RESET 'R'
#define PIL_REQ_STEP 'S'
#define PIL_REQ_FAULT 'F'
#define PIL_REQ_LAW 'L'
#define PIL_REQ_MEASURE 'M'
#define PIL_REPLY_ERROR 'e'
#define PIL_REPLY_CRASH 'x'

/* The protocol version in the hello reply: a host refuses an image of another. */
#define PIL_PROTOCOL 1u

void pil_main(void);
void pil_fault(uint32_t kind);

#endif /* EHA_PIL_H */
