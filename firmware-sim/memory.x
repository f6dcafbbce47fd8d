/* QEMU mps2-an386 (Cortex-M4F, AN386 FPGA image), from QEMU's hw/arm/mps2.c:
 *   0x0000_0000  ZBT SSRAM1, 4 MiB: the board boots from here; used as flash.
 *                  0x0000_0000 .. 0x0004_0000  firmware code and vectors (256 KiB)
 *                  0x0004_0000 .. 0x0040_0000  selector image slot (3.75 MiB, `.ksel`)
 *   0x2000_0000  ZBT SSRAM2/3, 4 MiB: RAM (.data, .bss, then the stack, which
 *                starts at the top and grows down; cortex-m-rt's default).
 *   0x4000_4000  CMSDK APB UART0: the host link (QEMU -serial).
 * The same firmware boots any image written to the slot (`cargo xtask flash-image`). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}

__image_slot_start = 0x00040000;
__image_slot_end = 0x00400000;
