/*
 * Bare-metal support for the MPS2 boards under QEMU: the reset handler and vector table,
 * semihosting (console, exit status) and newlib's few system calls, the CMSDK timer as an
 * instruction counter, and stack painting. Deliberately small; what a real board adds
 * (clocks, flash wait states, a UART) is left out.
 *
 * Semihosting: the program executes `bkpt 0xAB` with an operation in r0 and its argument
 * in r1; QEMU (`-semihosting-config enable=on,target=native`) performs it on the host.
 */
#include <errno.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <sys/stat.h>

#include "board.h"

/* Programs may declare main(void) or main(int, char **): both get argc = 1 here. */
int main(int argc, char **argv);

/* ------------------------------------------------------------------ semihosting */

#define SYS_WRITE0 0x04
#define SYS_EXIT_EXTENDED 0x20
#define ADP_STOPPED_APPLICATION_EXIT 0x20026

static int semihost(int op, const void *arg)
{
    register int r0 __asm__("r0") = op;
    register const void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void osp_board_puts(const char *s) { (void)semihost(SYS_WRITE0, s); }

void osp_board_exit(int status)
{
    /* The extended exit passes the status through: QEMU exits with it. */
    const uint32_t block[2] = {ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status};
    for (;;) (void)semihost(SYS_EXIT_EXTENDED, block);
}

/* newlib's system calls, for programs that use stdio (the firmware example): stdout and
 * stderr go to the console, the heap grows from the end of .bss. */
int _write(int fd, const char *buf, int len);
int _write(int fd, const char *buf, int len)
{
    /* Through SYS_WRITE0, NUL-terminated pieces: the console, whatever fd (1 or 2). */
    char chunk[129];
    int done = 0;
    (void)fd;
    while (done < len) {
        int k = 0;
        while (k < 128 && done + k < len) {
            chunk[k] = buf[done + k];
            k++;
        }
        chunk[k] = '\0';
        osp_board_puts(chunk);
        done += k;
    }
    return len;
}
int _read(int fd, char *buf, int len);
int _read(int fd, char *buf, int len) { (void)fd, (void)buf, (void)len; return 0; }
int _close(int fd);
int _close(int fd) { (void)fd; return -1; }
int _lseek(int fd, int off, int whence);
int _lseek(int fd, int off, int whence) { (void)fd, (void)off, (void)whence; return 0; }
int _fstat(int fd, struct stat *st);
int _fstat(int fd, struct stat *st) { (void)fd; st->st_mode = S_IFCHR; return 0; }
int _isatty(int fd);
int _isatty(int fd) { (void)fd; return 1; }
int _getpid(void);
int _getpid(void) { return 1; }
int _kill(int pid, int sig);
int _kill(int pid, int sig) { (void)pid, (void)sig; errno = EINVAL; return -1; }
void _exit(int status);
void _exit(int status) { osp_board_exit(status); for (;;) {} }
extern char end[], __stack_limit__[]; /* from mps2.ld */
static uint32_t *stack_limit(void) { return (uint32_t *)(void *)__stack_limit__; }

void *_sbrk(ptrdiff_t incr);
void *_sbrk(ptrdiff_t incr)
{
    static char *brk = end;
    char *prev = brk;
    if (incr > __stack_limit__ - brk) {
        errno = ENOMEM;
        return (void *)-1;
    }
    brk += incr;
    return prev;
}

/* ------------------------------------------------------------------ instruction counter */

/* CMSDK APB timer 0: counts down at the 25 MHz system clock. */
#define TIMER0_CTRL (*(volatile uint32_t *)0x40000000u)
#define TIMER0_VALUE (*(volatile uint32_t *)0x40000004u)
#define TIMER0_RELOAD (*(volatile uint32_t *)0x40000008u)

const uint32_t osp_board_tick_insns = 40; /* 1 ns per instruction / 25 MHz */

uint32_t osp_board_insns(void) { return (0xFFFFFFFFu - TIMER0_VALUE) * osp_board_tick_insns; }

/* ------------------------------------------------------------------ stack painting */

#define PAINT 0xC0FFEE55u
static uint32_t *painted_top;

void osp_board_stack_paint(void)
{
    /* From this leaf function's stack pointer (it pushes nothing at -O1 and above, so it
     * is the caller's) down to the stack's limit. */
    uint32_t *sp, *q;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    painted_top = sp;
    for (q = stack_limit(); q < sp; q++) *q = PAINT;
}

uint32_t osp_board_stack_used(void)
{
    uint32_t *q = stack_limit();
    while (q < painted_top && *q == PAINT) q++;
    return (uint32_t)((char *)painted_top - (char *)q);
}

/* ------------------------------------------------------------------ reset */

extern uint32_t __data_start__[], __data_end__[], __data_load__[], __bss_start__[], __bss_end__[], __stack_top__[];

void osp_reset_handler(void);
void osp_reset_handler(void)
{
    uint32_t *d, *s;
    /* Full access to the FPU (CP10, CP11) before any floating-point instruction. */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (d = __data_start__, s = __data_load__; d < __data_end__;) *d++ = *s++;
    for (d = __bss_start__; d < __bss_end__;) *d++ = 0;
    TIMER0_RELOAD = 0xFFFFFFFFu;
    TIMER0_VALUE = 0xFFFFFFFFu;
    TIMER0_CTRL = 1u; /* enable, no interrupt */
    {
        static char name[] = "firmware";
        static char *argv[] = {name, NULL};
        exit(main(1, argv)); /* flushes stdio, then _exit() */
    }
}

static void fault_handler(void)
{
    osp_board_puts("fault: hard fault or unexpected exception\n");
    osp_board_exit(99);
}

/* The vector table: initial stack pointer, then the handlers (Cortex-M ARMv7-M). */
typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) static const vector vectors[16] = {
    (vector)(uintptr_t)__stack_top__, osp_reset_handler, fault_handler, fault_handler,
    fault_handler, fault_handler, fault_handler, 0, 0, 0, 0, fault_handler, fault_handler, 0, fault_handler,
    fault_handler};
