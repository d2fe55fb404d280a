/* QEMU's mps2-an500 (Cortex-M7): 4 MiB of ZBT SSRAM at 0, of which the first 2 MiB stand for
   the chip's flash (the code, the tiny models and the int8 PASTEL must fit there); 4 MiB of
   SSRAM at 0x20000000 for data and the stack; 16 MiB of PSRAM at 0x60000000 for what a board
   keeps in external memory (the f32 PASTEL). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 2M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
  PSRAM : ORIGIN = 0x60000000, LENGTH = 16M
}

SECTIONS
{
  .psram : ALIGN(64) { KEEP(*(.psram .psram.*)); } > PSRAM
} INSERT AFTER .gnu.sgstubs;
