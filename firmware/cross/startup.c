// Start-up code for the test images on QEMU's mps2-an500 (Cortex-M7):
// vector table, reset handler (FPU on, .data copied, .bss zeroed, C/C++
// initialisers, argv from the semihosting command line, main, exit with its
// status), and fault handlers that print the fault registers and end the
// run with status 3. Test images only: the Teensy core has its own.
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "semihost.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack, _sstack;
extern void __libc_init_array(void);
extern void initialise_monitor_handles(void);
extern int main(int argc, char** argv);

#define REG(addr) (*(volatile uint32_t*)(addr))
#define SCB_CPACR REG(0xE000ED88u)
#define SCB_CCR REG(0xE000ED14u)
#define SCB_SHCSR REG(0xE000ED24u)
#define SCB_CFSR REG(0xE000ED28u)
#define SCB_HFSR REG(0xE000ED2Cu)
#define SCB_MMFAR REG(0xE000ED34u)
#define SCB_BFAR REG(0xE000ED38u)

void* __dso_handle = 0;  // crtbegin.o's, for __aeabi_atexit (static destructors)
void _init(void) {}  // no crti.o (-nostartfiles): __libc_init_array calls these
void _fini(void) {}

void tfw_semihost_exit(int status) {
  fflush(stdout);
  fflush(stderr);
  // SYS_EXIT_EXTENDED: {reason ADP_Stopped_ApplicationExit, status}.
  const uint32_t block[2] = {0x20026u, (uint32_t)status};
  tfw_semihost(TFW_SYS_EXIT_EXTENDED, block);
  for (;;) {
  }
}

static char cmdline[512];
static char* argv_buf[16];

static int get_args(void) {
  struct {
    char* buf;
    uint32_t len;
  } blk = {cmdline, sizeof cmdline - 1};
  if (tfw_semihost(TFW_SYS_GET_CMDLINE, &blk) != 0) return 0;
  cmdline[sizeof cmdline - 1] = 0;
  int argc = 0;
  char* p = cmdline;
  while (*p && argc < 15) {
    while (*p == ' ') *p++ = 0;
    if (!*p) break;
    argv_buf[argc++] = p;
    while (*p && *p != ' ') ++p;
  }
  argv_buf[argc] = 0;
  return argc;
}

static void hex32(char* out, uint32_t v) {
  for (int i = 7; i >= 0; --i, v >>= 4) out[i] = "0123456789abcdef"[v & 15u];
  out[8] = 0;
}

// Common fault report: frame = the stacked r0-r3, r12, lr, pc, xpsr.
void tfw_fault_report(const uint32_t* frame, uint32_t exc) {
  char line[160];
  char h[9];
  strcpy(line, "FAULT exception ");
  hex32(h, exc);
  strcat(line, h);
  strcat(line, " CFSR ");
  hex32(h, SCB_CFSR);
  strcat(line, h);
  strcat(line, " HFSR ");
  hex32(h, SCB_HFSR);
  strcat(line, h);
  strcat(line, " MMFAR ");
  hex32(h, SCB_MMFAR);
  strcat(line, h);
  strcat(line, " BFAR ");
  hex32(h, SCB_BFAR);
  strcat(line, h);
  strcat(line, " PC ");
  hex32(h, frame[6]);
  strcat(line, h);
  strcat(line, " LR ");
  hex32(h, frame[5]);
  strcat(line, h);
  strcat(line, "\n");
  tfw_semihost_puts(line);
  const uint32_t block[2] = {0x20026u, 3u};
  tfw_semihost(TFW_SYS_EXIT_EXTENDED, block);
  for (;;) {
  }
}

__attribute__((naked)) void Fault_Handler(void) {
  __asm__ volatile(
      "tst lr, #4\n"
      "ite eq\n"
      "mrseq r0, msp\n"
      "mrsne r0, psp\n"
      "mrs r1, ipsr\n"
      "b tfw_fault_report\n");
}

__attribute__((noreturn)) void Reset_Handler(void) {
  // FPU: full access to CP10/CP11 before any floating-point instruction.
  SCB_CPACR |= (0xFu << 20);
  __asm__ volatile("dsb\n isb" ::: "memory");
  // Trap integer division by zero (the core returns 0 silently otherwise);
  // route MemManage, BusFault and UsageFault to their own vectors.
  SCB_CCR |= (1u << 4);
  SCB_SHCSR |= (1u << 16) | (1u << 17) | (1u << 18);
  const uint32_t* src = &_sidata;
  for (uint32_t* dst = &_sdata; dst < &_edata;) *dst++ = *src++;
  for (uint32_t* dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  initialise_monitor_handles();
  __libc_init_array();
  const int argc = get_args();
  tfw_semihost_exit(main(argc, argv_buf));
}

// ---- stack high-water mark
#define STACK_PATTERN 0xA5C3E1F7u
static uint32_t* painted_sp;
static uint32_t* painted_top;
static uint32_t* painted_bottom;

void tfw_stack_paint(size_t bytes) {
  uint32_t* sp;
  __asm__ volatile("mov %0, sp" : "=r"(sp));
  painted_sp = sp;
  painted_top = sp - 32;  // leave this function's own frame alone
  painted_bottom = painted_top - bytes / sizeof(uint32_t);
  if (painted_bottom < &_sstack) painted_bottom = &_sstack;
  for (uint32_t* p = painted_bottom; p < painted_top; ++p) *p = STACK_PATTERN;
}

size_t tfw_stack_used(void) {
  uint32_t* p = painted_bottom;
  while (p < painted_top && *p == STACK_PATTERN) ++p;
  // Bytes below the caller's stack pointer at tfw_stack_paint() (the top 128
  // bytes are not checked and count as used).
  return (size_t)(painted_sp - p) * sizeof(uint32_t);
}

__attribute__((section(".vectors"), used)) void (*const tfw_vectors[16])(void) = {
    (void (*)(void))(&_estack),
    Reset_Handler,
    Fault_Handler,  // NMI
    Fault_Handler,  // HardFault
    Fault_Handler,  // MemManage
    Fault_Handler,  // BusFault
    Fault_Handler,  // UsageFault
    0, 0, 0, 0,
    Fault_Handler,  // SVCall
    Fault_Handler,  // DebugMonitor
    0,
    Fault_Handler,  // PendSV
    Fault_Handler,  // SysTick
};
