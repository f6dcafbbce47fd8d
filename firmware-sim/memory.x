/* QEMU mps2-an386 (Cortex-M4F, AN386 FPGA image):
 *   0x0000_0000  ZBT SSRAM1, 4 MiB: boots here; used as flash (code, vectors).
 *   0x2000_0000  ZBT SSRAM2/3, 4 MiB: RAM (data, bss, stack).
 * The stack starts at the top of RAM and grows down (cortex-m-rt default). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
