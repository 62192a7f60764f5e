/*
 * What a test or benchmark program needs from the board, so the same program runs on the
 * build machine (tests/c/board_host.c) and on the MPS2 targets under QEMU (board_mps2.c):
 * text out, an exit status, an instruction counter, and the stack's high-water mark.
 */
#ifndef OSP_BOARD_H
#define OSP_BOARD_H

#include <stdint.h>

/** Write a NUL-terminated string to the console (semihosting on the targets). */
void osp_board_puts(const char *s);

/** End the program with this status (QEMU exits with it). */
void osp_board_exit(int status);

/** Instructions executed so far, modulo 2^32, in steps of OSP_BOARD_TICK_INSNS; 0 on the
 *  host. Under QEMU with `-icount shift=0` virtual time advances 1 ns per instruction, and
 *  this reads a 25 MHz timer: 40 instructions per tick. (Instructions, not cycles: QEMU
 *  models no pipeline, caches, flash wait states or FPU latencies.) */
uint32_t osp_board_insns(void);

/** Resolution of osp_board_insns(), instructions. */
extern const uint32_t osp_board_tick_insns;

/** Fill the unused stack below the caller's frame with a pattern (stack painting) ... */
void osp_board_stack_paint(void);
/** ... and return the bytes used below that point since, by the deepest overwritten word
 *  (0 on the host: there the figures come from -fstack-usage). */
uint32_t osp_board_stack_used(void);

#endif
