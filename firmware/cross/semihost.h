// ARM semihosting calls (the BKPT 0xAB trap QEMU answers with
// -semihosting-config enable=on,target=native). Test images only: the
// firmware proper never calls these.
#pragma once

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

enum {
  TFW_SYS_WRITE0 = 0x04,
  TFW_SYS_GET_CMDLINE = 0x15,
  TFW_SYS_EXIT = 0x18,
  TFW_SYS_EXIT_EXTENDED = 0x20,
};

static inline uintptr_t tfw_semihost(uintptr_t op, const void* arg) {
  register uintptr_t r0 __asm__("r0") = op;
  register const void* r1 __asm__("r1") = arg;
  __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
  return r0;
}

// Write a NUL-terminated string to the host's stdout, bypassing stdio.
static inline void tfw_semihost_puts(const char* s) { tfw_semihost(TFW_SYS_WRITE0, s); }

// End the emulation with this exit status (QEMU exits with it).
void tfw_semihost_exit(int status) __attribute__((noreturn));

// Stack high-water mark: tfw_stack_paint(n) fills n bytes of the free stack
// below the caller's frame with a pattern; tfw_stack_used() returns how many
// bytes of that region have been written since (the deepest point reached).
void tfw_stack_paint(size_t bytes);
size_t tfw_stack_used(void);

#ifdef __cplusplus
}
#endif
