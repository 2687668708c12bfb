/* QEMU's mps2-an500 (ARM MPS2 FPGA image AN500, Cortex-M7): 4 MB ZBT SSRAM1
   at 0x00000000 holds the image (the vector table at 0, where the core reads
   its initial SP and reset vector), 4 MB ZBT SSRAM2/3 at 0x20000000 the data,
   the heap (for newlib's stdio in the test images only) and the stack.
   Test images only: on the Teensy, PlatformIO uses the Teensy core's script. */
MEMORY
{
  CODE (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
  RAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

ENTRY(Reset_Handler)

_stack_size = 256K;
_estack = ORIGIN(RAM) + LENGTH(RAM);

SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > CODE
  .text : {
    *(.text .text.*)
    *(.rodata .rodata.*)
    KEEP(*(.init)) KEEP(*(.fini))
    . = ALIGN(8);
  } > CODE
  .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > CODE
  .ARM.exidx : {
    __exidx_start = .;
    *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    __exidx_end = .;
  } > CODE
  .preinit_array : {
    PROVIDE_HIDDEN(__preinit_array_start = .);
    KEEP(*(.preinit_array))
    PROVIDE_HIDDEN(__preinit_array_end = .);
  } > CODE
  .init_array : {
    PROVIDE_HIDDEN(__init_array_start = .);
    KEEP(*(SORT(.init_array.*)))
    KEEP(*(.init_array))
    PROVIDE_HIDDEN(__init_array_end = .);
  } > CODE
  .fini_array : {
    PROVIDE_HIDDEN(__fini_array_start = .);
    KEEP(*(SORT(.fini_array.*)))
    KEEP(*(.fini_array))
    PROVIDE_HIDDEN(__fini_array_end = .);
  } > CODE
  . = ALIGN(8);
  _sidata = .;

  .data : AT(_sidata) {
    . = ALIGN(8);
    _sdata = .;
    *(.data .data.*)
    . = ALIGN(8);
    _edata = .;
  } > RAM
  .bss (NOLOAD) : {
    . = ALIGN(8);
    _sbss = .;
    *(.bss .bss.* COMMON)
    . = ALIGN(8);
    _ebss = .;
  } > RAM
  /* newlib's heap (stdio buffers in the test images) from the end of .bss up
     to the stack; the stack is the top _stack_size of RAM. */
  end = ALIGN(_ebss, 8);
  __end__ = end;
  _sstack = _estack - _stack_size;
  __heap_limit = _sstack;
  ASSERT(end + 64K <= _sstack, "RAM overflow: less than 64 KB left for the heap")
}
