#!/bin/sh
# What the cross build checks in firmware/lib's Cortex-M7 objects (it fails
# the build): no heap (malloc/new and friends, sbrk), no static initialiser
# (.init_array / .ctors: constructors that run before main), no thread-safe
# static guards, no C++ exception or RTTI machinery, no stdio.
set -eu
nm="${ARM_PREFIX:-arm-none-eabi-}nm"
objdump="${ARM_PREFIX:-arm-none-eabi-}objdump"
bad=0
forbidden='^(malloc|calloc|realloc|free|_sbrk|_sbrk_r|_malloc_r|_free_r|_Znw[jm]|_Zna[jm]|_Zdl[Pv]|_Zda[Pv]|_ZdlPv[jm]|_ZdaPv[jm]|__cxa_guard_acquire|__cxa_guard_release|__cxa_atexit|__aeabi_atexit|__cxa_throw|__cxa_allocate_exception|__gxx_personality_v0|_ZTI.*|printf|sprintf|snprintf|puts|fwrite|_impure_ptr)$'
for o in "$@"; do
  syms=$("$nm" -u "$o" | awk '{print $2}' | grep -E "$forbidden" || true)
  if [ -n "$syms" ]; then
    echo "check_lib: $o uses forbidden symbols (heap / static guard / exceptions / stdio):" $syms >&2
    bad=1
  fi
  secs=$("$objdump" -h "$o" | awk '{print $2}' | grep -E '^\.(init_array|ctors|preinit_array)' || true)
  if [ -n "$secs" ]; then
    echo "check_lib: $o has a static initialiser (runs before main):" $secs >&2
    bad=1
  fi
done
[ "$bad" -eq 0 ] || exit 1
echo "check_lib: $# objects: no heap, no static initialisers, no exceptions/RTTI, no stdio"
