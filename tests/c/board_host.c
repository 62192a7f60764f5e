/* The board of tests/c/target_run.c on the build machine: no instruction counter, no stack
 * painting (there the figures come from QEMU and -fstack-usage), stdio for the rest. */
#include <stdio.h>
#include <stdlib.h>

#include "board.h"

void osp_board_puts(const char *s) { fputs(s, stdout); }
void osp_board_exit(int status) { exit(status); }
const uint32_t osp_board_tick_insns = 0;
uint32_t osp_board_insns(void) { return 0; }
void osp_board_stack_paint(void) {}
uint32_t osp_board_stack_used(void) { return 0; }
